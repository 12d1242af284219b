"""The report of evaluation directories: Table I and II with paired bootstrap intervals.

:func:`build_report` reads nothing but what
:func:`~ontrack.formats.evaluation.reading.load_evaluation` returns: one row per evaluation, each
metric's mean over the original-scene rows with a
percentile bootstrap interval, and its change against the baseline paired over the samples both
evaluated (the package docstring has the details).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ontrack.formats.evaluation.files import AttackProtocol, variant_label
from ontrack.formats.evaluation.reading import Evaluation
from ontrack.reporting._pairing import (
    Bootstrap,
    attack_protocol_of,
    attacked_means,
    attacked_samples,
    matched_rows,
    present_metrics,
    quiet_statistics,
)
from ontrack.reporting.exports import join_attack_exports
from ontrack.reporting.paper import TABLE1_METRICS, PaperDataset
from ontrack.reporting.tables import AttackDetail, AttackRow, Report, ReportRow
from ontrack.reporting.worst_case import worst_case_row
from ontrack.scoring.stats import bootstrap_mean, paired_change


def _unique_names(evaluations: Sequence[Evaluation]) -> list[str]:
    seen: dict[str, int] = {}
    names = []
    for e in evaluations:
        n = seen.get(e.name, 0) + 1
        seen[e.name] = n
        names.append(e.name if n == 1 else f"{e.name} ({n})")
    return names


def _find_baseline(
    evaluations: Sequence[Evaluation], names: Sequence[str], baseline: str | None
) -> int:
    if baseline is None:
        return 0
    for i, (e, n) in enumerate(zip(evaluations, names, strict=True)):
        if baseline in (n, e.name, str(e.path), e.path.name):
            return i
    raise ValueError(
        f"--baseline: no evaluation named {baseline!r} (names: {', '.join(names)}; a directory "
        "path works too)"
    )


def build_report(
    evaluations: Sequence[Evaluation],
    *,
    baseline: str | None = None,
    paper: PaperDataset | None = None,
    attack_detail: AttackDetail = "none",
    resamples: int = 2000,
    seed: int = 0,
) -> Report:
    """Compute a report of evaluations (the package docstring).

    Args:
        evaluations: at least one evaluation; the evaluation of an attack export joins the
            evaluation of original scenes listed before it
            (:func:`~ontrack.reporting.exports.join_attack_exports`).
        baseline: name (or directory) of the evaluation the changes are measured against; the
            first one when None.
        paper: also show the paper's numbers of this dataset.
        attack_detail: Table II columns per attack ``"kind"`` or per ``"power"`` (kind and
            power) besides the overall attacked Offroad.
        resamples: bootstrap resamples of every interval.
        seed: bootstrap seed (the same seed gives the same report).

    Raises:
        ValueError: for no evaluation, a baseline that names none of them, or an attack
            export's evaluation that does not pair with the one before it.
    """
    if not evaluations:
        raise ValueError("evaluations: expected at least one evaluation directory")
    evaluations, joined_notes = join_attack_exports(evaluations)
    names = _unique_names(evaluations)
    b = _find_baseline(evaluations, names, baseline)
    order = [b, *(i for i in range(len(evaluations)) if i != b)]
    present = present_metrics(evaluations)
    report = Report(baseline=names[b], metrics=present, rows=[], paper=paper)
    report.notes.extend(joined_notes)
    for m in TABLE1_METRICS:
        lacking = [names[i] for i, e in enumerate(evaluations) if m not in e.metrics]
        if lacking:
            report.notes.append(f"{', '.join(lacking)}: no {m!r} column (shown as n/a)")
    kw = Bootstrap(resamples=resamples, seed=seed)
    with quiet_statistics():
        _fill(report, evaluations, names, b, order, present, attack_detail, kw)
    return report


def _fill(
    report: Report,
    evaluations: Sequence[Evaluation],
    names: Sequence[str],
    b: int,
    order: Sequence[int],
    present: Sequence[str],
    attack_detail: AttackDetail,
    kw: Bootstrap,
) -> None:
    base = evaluations[b]
    for i in order:
        e = evaluations[i]
        row = ReportRow(
            name=names[i],
            samples=int(e.original.sum()),
            values={m: bootstrap_mean(e.values(m)[e.original], **kw) for m in present},
        )
        if i != b:
            ib, io_ = matched_rows(base, e, base.original, e.original)
            row.paired = len(ib)
            row.change = {
                m: paired_change(base.values(m)[ib], e.values(m)[io_], **kw) for m in present
            }
            n_base = int(base.original.sum())
            if row.paired != n_base or row.paired != row.samples:
                report.notes.append(
                    f"{names[i]} and {names[b]} did not evaluate the same samples ({row.samples} "
                    f"and {n_base}); its changes use the {row.paired} samples both evaluated"
                )
        report.rows.append(row)
    if any(e.has_attacks for e in evaluations):
        report.attack_protocol = attack_protocol_of(evaluations)
        report.attack_rows = [
            _attack_row(evaluations[i], names[i], base if i != b else None, attack_detail, kw)
            for i in order
        ]
        for i in order:
            if not evaluations[i].has_attacks:
                report.notes.append(f"{names[i]}: no attacked rows (Table II shows n/a)")
        if report.attack_protocol == AttackProtocol.S_ATTACK:
            report.worst_case_rows = [
                worst_case_row(evaluations[i], names[i], base if i != b else None, kw)
                for i in order
            ]


def _attack_row(
    e: Evaluation,
    name: str,
    base: Evaluation | None,
    detail: AttackDetail,
    kw: Bootstrap,
) -> AttackRow:
    off = e.values("offroad")
    attacked = ~e.original
    # Each sample's original value paired with the mean of its attacked variants, and that
    # mean with the baseline's of the same sample.
    by_sample = attacked_samples(e, base)
    versus = by_sample.against_baseline
    row = AttackRow(
        name=name,
        original=bootstrap_mean(off[e.original], **kw),
        attacked=bootstrap_mean(np.array(list(by_sample.means.values()), dtype=np.float64), **kw),
        increase=paired_change(by_sample.original, by_sample.attacked, **kw),
        change=None if versus is None else paired_change(*versus, **kw),
    )
    if detail != "none":
        labels = np.array(
            [
                k if detail == "kind" else variant_label(k, p, signed=True)
                for k, p in zip(e.attack_kind, e.attack_power, strict=True)
            ],
            dtype=object,
        )
        for label in sorted(set(labels[attacked])):
            # Whole samples again: a kind's powers of one sample are one draw, not several.
            per_sample = attacked_means(e, labels == label)
            row.detail[str(label)] = bootstrap_mean(
                np.array(list(per_sample.values()), dtype=np.float64), **kw
            )
    return row
