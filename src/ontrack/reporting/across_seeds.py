"""The report across training seeds: Table I and II with intervals over seeds and samples.

One row per recipe (:class:`SeedGroup`: one evaluation per training seed). Every number is the
mean over seeds with a Student-t interval across seeds; each change against the row's baseline
also comes as one paired bootstrap over the (seed, sample) pairs both rows evaluated. Acceptance
checks (:class:`~ontrack.reporting.tables.Check`) are decided on the changes across
seeds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ontrack.formats.evaluation.files import AttackProtocol
from ontrack.formats.evaluation.reading import Evaluation
from ontrack.reporting._pairing import (
    Bootstrap,
    attack_protocol_of,
    attacked_pairs,
    attacked_samples,
    matched_rows,
    present_metrics,
    quiet_statistics,
)
from ontrack.reporting.tables import (
    COLUMNS,
    AttackRow,
    Check,
    CheckResult,
    Report,
    ReportRow,
)
from ontrack.scoring.stats import paired_change, seed_interval


@dataclass(frozen=True)
class SeedGroup:
    """One row of a report across training seeds: one recipe, one evaluation per seed.

    Attributes:
        name: row name.
        slug: the row's key (what checks and ``baseline`` refer to).
        evaluations: training seed -> the evaluation of that seed's final checkpoint.
        baseline: slug of the row this one is compared with; None: the first row (which
            itself is compared with nothing).
    """

    name: str
    slug: str
    evaluations: Mapping[int, Evaluation]
    baseline: str | None = None


def _relative_change(base: NDArray[np.float64], cand: NDArray[np.float64]) -> float:
    """``100 (mean(cand) - mean(base)) / mean(base)`` over the pairs both finite (NaN if none)."""
    keep = np.isfinite(base) & np.isfinite(cand)
    if not keep.any():
        return math.nan
    mb = float(base[keep].mean())
    return math.nan if mb == 0 else 100.0 * (float(cand[keep].mean()) - mb) / mb


def _finite_mean(values: NDArray[np.float64]) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else math.nan


def _pooled(group: SeedGroup) -> Evaluation:
    """The evaluations of every seed as one, each row keyed by (seed, sample)."""
    seeds = sorted(group.evaluations)
    parts = [group.evaluations[k] for k in seeds]
    names = list(dict.fromkeys(m for e in parts for m in e.metrics))

    def cat(arrays: Sequence[NDArray[Any]], dtype: Any) -> NDArray[Any]:
        return np.concatenate(arrays) if arrays else np.zeros(0, dtype=dtype)

    return Evaluation(
        path=parts[0].path.parent if parts else Path(group.slug),
        name=group.name,
        summary=None,
        keys=cat(
            [
                np.array([f"s{k}|{x}" for x in e.keys], object)
                for k, e in zip(seeds, parts, strict=True)
            ],
            object,
        ),
        sample_id=cat(
            [
                np.array([f"s{k}/{x}" for x in e.sample_id], object)
                for k, e in zip(seeds, parts, strict=True)
            ],
            object,
        ),
        attack_kind=cat([e.attack_kind for e in parts], object),
        attack_power=cat([e.attack_power for e in parts], np.float64),
        metrics={m: cat([e.values(m) for e in parts], np.float64) for m in names},
    )


def _attack_estimates(e: Evaluation, base: Evaluation | None) -> tuple[float, float, float, float]:
    """One seed's Table II numbers: original, attacked, vs original (%), vs baseline (%)."""
    by_sample = attacked_samples(e, base)
    versus = by_sample.against_baseline
    means = by_sample.means
    attacked = float(np.mean(list(means.values()))) if means else math.nan
    return (
        _finite_mean(e.values("offroad")[e.original]),
        attacked,
        _relative_change(by_sample.original, by_sample.attacked),
        math.nan if versus is None else _relative_change(*versus),
    )


def build_seed_report(
    groups: Sequence[SeedGroup],
    *,
    checks: Sequence[Check] = (),
    title: str | None = None,
    resamples: int = 2000,
    seed: int = 0,
) -> Report:
    """A report across training seeds: Table I (and II) with intervals over seeds and samples.

    For each row and metric: the mean over seeds of each seed's mean (over its original-scene
    samples) with the Student-t interval across seeds (:func:`seed_interval`); the change
    against the row's baseline in % as (a) the mean of the per-seed paired changes (seed ``k``
    of the row against seed ``k`` of its baseline, over the samples both evaluated) with the
    Student-t interval across seeds, and (b) one paired bootstrap over the (seed, sample)
    pairs both rows evaluated, pooled over seeds. Table II follows when some evaluation holds
    attacked rows, with the same two kinds of interval.

    Args:
        groups: the rows; the first is the baseline of every row that names none.
        checks: acceptance targets to evaluate (:class:`Check`).
        title: heading of the report.
        resamples: bootstrap resamples of the pooled intervals.
        seed: bootstrap seed.

    Raises:
        ValueError: for no rows, duplicate slugs, a baseline or check naming an unknown row, or
            a row without evaluations.
    """
    if not groups:
        raise ValueError("runs: expected at least one row")
    by_slug = {g.slug: g for g in groups}
    if len(by_slug) != len(groups):
        raise ValueError(f"runs: duplicate slugs in {[g.slug for g in groups]}")
    for g in groups:
        if not g.evaluations:
            raise ValueError(f"{g.slug}: no evaluation of any seed")
        if g.baseline is not None and g.baseline not in by_slug:
            raise ValueError(
                f"{g.slug}: baseline {g.baseline!r} is not a row ({', '.join(by_slug)})"
            )
    for c in checks:
        if c.row not in by_slug:
            raise ValueError(f"checks: row {c.row!r} is not a row ({', '.join(by_slug)})")
        if c.metric not in COLUMNS and c.metric != "offroad_attacked":
            raise ValueError(
                f"checks: metric {c.metric!r} of row {c.row!r} is not one of "
                f"{', '.join([*COLUMNS, 'offroad_attacked'])}"
            )
        if c.change_at_most is None and c.change_at_least is None:
            raise ValueError(f"checks: row {c.row!r}, {c.metric}: no change_at_most / _at_least")
    first = groups[0]
    pooled = {g.slug: _pooled(g) for g in groups}
    everything = list(pooled.values())
    present = present_metrics(everything)
    report = Report(baseline=first.name, metrics=present, rows=[], across_seeds=True, title=title)
    kw = Bootstrap(resamples=resamples, seed=seed)
    with quiet_statistics():
        for g in groups:
            report.rows.append(_seed_row(report, g, by_slug, pooled, present, kw))
        if any(e.has_attacks for e in everything):
            report.attack_protocol = attack_protocol_of(
                [e for g in groups for e in g.evaluations.values()]
            )
            report.attack_rows = [_seed_attack_row(report, g, by_slug, pooled, kw) for g in groups]
            if report.attack_protocol == AttackProtocol.S_ATTACK:
                report.notes.append(
                    "s-attack protocol: the worst case of SOR / HOR over powers is reported per "
                    "evaluation (ontrack report), not across seeds"
                )
    counts = sorted({len(g.evaluations) for g in groups})
    if counts[0] < 3:
        report.notes.append(
            f"rows with {counts[0]} seed(s): intervals across fewer than 3 seeds are wide or "
            "undefined"
        )
    report.checks = [_check(c, report, by_slug) for c in checks]
    return report


def _baseline_of(g: SeedGroup, by_slug: Mapping[str, SeedGroup], first: str) -> SeedGroup | None:
    if g.baseline is not None:
        return None if g.baseline == g.slug else by_slug[g.baseline]
    return None if g.slug == first else by_slug[first]


def _seed_row(
    report: Report,
    g: SeedGroup,
    by_slug: Mapping[str, SeedGroup],
    pooled: Mapping[str, Evaluation],
    present: Sequence[str],
    kw: Bootstrap,
) -> ReportRow:
    seeds = sorted(g.evaluations)
    row = ReportRow(
        name=g.name,
        samples=min(int(g.evaluations[k].original.sum()) for k in seeds),
        values={
            m: seed_interval(
                [_finite_mean(g.evaluations[k].values(m)[g.evaluations[k].original]) for k in seeds]
            )
            for m in present
        },
        seeds=len(seeds),
    )
    base = _baseline_of(g, by_slug, next(iter(by_slug)))
    if base is None:
        return row
    row.against = base.name
    common = [k for k in seeds if k in base.evaluations]
    missing = sorted(set(seeds) ^ set(base.evaluations))
    if missing:
        report.notes.append(
            f"{g.name} and {base.name}: seeds {missing} are not in both; their changes use "
            f"seeds {common}"
        )
    pairs = {
        k: matched_rows(
            base.evaluations[k],
            g.evaluations[k],
            base.evaluations[k].original,
            g.evaluations[k].original,
        )
        for k in common
    }
    row.change = {
        m: seed_interval(
            [
                _relative_change(
                    base.evaluations[k].values(m)[pairs[k][0]],
                    g.evaluations[k].values(m)[pairs[k][1]],
                )
                for k in common
            ]
        )
        for m in present
    }
    pb, pe = pooled[base.slug], pooled[g.slug]
    ib, io_ = matched_rows(pb, pe, pb.original, pe.original)
    row.paired = len(ib)
    row.pooled = {m: paired_change(pb.values(m)[ib], pe.values(m)[io_], **kw) for m in present}
    return row


def _seed_attack_row(
    report: Report,
    g: SeedGroup,
    by_slug: Mapping[str, SeedGroup],
    pooled: Mapping[str, Evaluation],
    kw: Bootstrap,
) -> AttackRow:
    seeds = sorted(g.evaluations)
    base = _baseline_of(g, by_slug, next(iter(by_slug)))
    if not all(g.evaluations[k].has_attacks for k in seeds):
        report.notes.append(
            f"{g.name}: some seeds have no attacked rows (Table II uses the others)"
        )
    per_seed = [
        _attack_estimates(
            g.evaluations[k],
            None if base is None or k not in base.evaluations else base.evaluations[k],
        )
        for k in seeds
        if g.evaluations[k].has_attacks
    ]
    columns = [[p[i] for p in per_seed] for i in range(4)]
    row = AttackRow(
        name=g.name,
        original=seed_interval(columns[0]),
        attacked=seed_interval(columns[1]),
        increase=seed_interval(columns[2]),
        change=None if base is None else seed_interval(columns[3]),
    )
    if base is not None:
        row.pooled = paired_change(*attacked_pairs(pooled[base.slug], pooled[g.slug]), **kw)
    return row


def _check(c: Check, report: Report, by_slug: Mapping[str, SeedGroup]) -> CheckResult:
    index = list(by_slug).index(c.row)  # rows are in the groups' order
    row = report.rows[index]
    if c.metric == "offroad_attacked":
        change = report.attack_rows[index].change if report.attack_rows else None
    else:
        change = row.change.get(c.metric)
    name, against = row.name, row.against or ""
    if change is None or not math.isfinite(change.estimate):
        return CheckResult(c, name, against, change, None)
    value = {"estimate": change.estimate, "low": change.low, "high": change.high}[c.compare]
    passed = (c.change_at_most is None or value <= c.change_at_most) and (
        c.change_at_least is None or value >= c.change_at_least
    )
    return CheckResult(c, name, against, change, passed)
