"""Reports of evaluation directories: the paper's Table I and II, with paired statistics.

:func:`build_report` reads nothing but what :func:`~ontrack.evaluation.results.load_evaluation`
returns and computes, per evaluation and metric, the mean over the original-scene rows with a
percentile bootstrap interval (:func:`~ontrack.evaluation.stats.bootstrap_mean`), and for every
evaluation but the baseline the relative change of each metric against the baseline, in percent,
with a **paired** bootstrap interval over the samples both evaluated
(:func:`~ontrack.evaluation.stats.paired_change`; rows are matched on ``sample_id`` and the
attack columns). Evaluations of different sample sets are compared on their common samples
only, and the report says so in a note with the counts.

When some evaluation holds attacked rows (``attack_kind != "none"``) a Table II section follows:
Offroad on the original scenes and on the attacked ones (the plain mean over every attacked
row: all variants and samples, as the paper's Table II), optionally per attack kind or per
(kind, power). The statistics of the attacked Offroad resample whole samples, each sample's
attacked value being its mean over its variants (the estimate is then the mean over every
attacked row when every variant is defined): its interval, the attacked-vs-original change
(paired with the sample's original value) and the change against the baseline (paired with the
baseline's attacked value of the same sample).

:func:`render` writes a report as Markdown, CSV (one row per number, for machines) or LaTeX;
:func:`print_report` shows it as Rich tables.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, TypedDict

import numpy as np
from numpy.typing import NDArray
from scipy.stats import DegenerateDataWarning

from ontrack.evaluation.paper import TABLE1, TABLE2, PaperDataset, baseline_of
from ontrack.evaluation.results import Evaluation
from ontrack.evaluation.stats import Interval, bootstrap_mean, paired_change

__all__ = [
    "COLUMNS",
    "AttackRow",
    "Report",
    "ReportFormat",
    "ReportRow",
    "build_report",
    "print_report",
    "render",
]

ReportFormat = Literal["md", "csv", "tex"]
AttackDetail = Literal["none", "kind", "power"]

#: Metric -> column label, in the order of the paper's Table I and then our readable rates.
#: The first six are always shown; the others where some evaluation defines them.
COLUMNS: dict[str, str] = {
    "min_ade": "minADE",
    "min_fde": "minFDE",
    "miss_rate": "MR",
    "offroad": "Offroad",
    "direction": "Direction",
    "diversity": "Diversity",
    "brier_min_fde": "brier-minFDE",
    "miss_rate_max": "MR (max)",
    "offroad_point_rate": "Off-point rate",
    "offroad_mode_rate": "Off-mode rate",
    "wrong_direction_rate": "Wrong-dir rate",
    "maneuver_coverage": "Coverage",
    "maneuver_coverage_multi": "Coverage (multi)",
}
_ALWAYS = ("min_ade", "min_fde", "miss_rate", "offroad", "direction", "diversity")


@dataclass
class ReportRow:
    """One evaluation's row of Table I.

    Attributes:
        name: the evaluation's (unique) name in the report.
        samples: original-scene rows it holds.
        values: metric -> mean with its bootstrap interval over its own samples.
        change: metric -> relative change against the baseline (%), paired over the common
            samples; empty for the baseline itself.
        paired: samples both this evaluation and the baseline evaluated.
    """

    name: str
    samples: int
    values: dict[str, Interval]
    change: dict[str, Interval] = field(default_factory=dict)
    paired: int = 0


@dataclass
class AttackRow:
    """One evaluation's row of Table II (Offroad).

    Attributes:
        name: the evaluation's name.
        original: Offroad on the original scenes.
        attacked: Offroad over the attacked rows (per-sample means over the variants, resampled
            by sample).
        increase: attacked vs original (%), paired per sample.
        change: attacked Offroad against the baseline's (%), paired per sample (each sample's
            mean over its variants); None for the baseline.
        detail: column label -> attacked Offroad of that kind (or kind and power).
    """

    name: str
    original: Interval
    attacked: Interval
    increase: Interval
    change: Interval | None
    detail: dict[str, Interval] = field(default_factory=dict)


@dataclass
class Report:
    """Everything a report shows (numbers only; :func:`render` formats them).

    Attributes:
        baseline: name of the baseline evaluation.
        metrics: the Table I metrics shown, in order.
        rows: Table I rows, the baseline first.
        notes: what a reader must know (sample sets that differ, missing metrics).
        attack_rows: Table II rows (empty when no evaluation holds attacked rows).
        paper: the paper's dataset shown side by side, if any.
        confidence: the intervals' level.
    """

    baseline: str
    metrics: list[str]
    rows: list[ReportRow]
    notes: list[str] = field(default_factory=list)
    attack_rows: list[AttackRow] = field(default_factory=list)
    paper: PaperDataset | None = None
    confidence: float = 0.95


class _Bootstrap(TypedDict):
    resamples: int
    seed: int


def _unique_names(evaluations: Sequence[Evaluation]) -> list[str]:
    seen: dict[str, int] = {}
    names = []
    for e in evaluations:
        n = seen.get(e.name, 0) + 1
        seen[e.name] = n
        names.append(e.name if n == 1 else f"{e.name} ({n})")
    return names


def _index(e: Evaluation, mask: NDArray[np.bool_]) -> dict[str, int]:
    return {str(k): int(i) for i, k in zip(np.flatnonzero(mask), e.keys[mask], strict=True)}


def _pairs(
    base: Evaluation, other: Evaluation, mask_base: NDArray[np.bool_], mask_other: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Row indices of the rows both hold (same key), in the baseline's order."""
    other_index = _index(other, mask_other)
    ib, io_ = [], []
    for i in np.flatnonzero(mask_base):
        j = other_index.get(str(base.keys[i]))
        if j is not None:
            ib.append(int(i))
            io_.append(j)
    return np.asarray(ib, dtype=np.int64), np.asarray(io_, dtype=np.int64)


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
    """Compute a report of evaluations (module docstring).

    Args:
        evaluations: at least one evaluation.
        baseline: name (or directory) of the evaluation the changes are measured against; the
            first one when None.
        paper: also show the paper's numbers of this dataset.
        attack_detail: Table II columns per attack ``"kind"`` or per ``"power"`` (kind and
            power) besides the overall attacked Offroad.
        resamples: bootstrap resamples of every interval.
        seed: bootstrap seed (the same seed gives the same report).

    Raises:
        ValueError: for no evaluation, or a baseline that names none of them.
    """
    if not evaluations:
        raise ValueError("evaluations: expected at least one evaluation directory")
    names = _unique_names(evaluations)
    b = _find_baseline(evaluations, names, baseline)
    order = [b, *(i for i in range(len(evaluations)) if i != b)]
    present = [
        m
        for m in COLUMNS
        if m in _ALWAYS or any(np.isfinite(e.values(m)[e.original]).any() for e in evaluations)
    ]
    report = Report(baseline=names[b], metrics=present, rows=[], paper=paper)
    for m in _ALWAYS:
        lacking = [names[i] for i, e in enumerate(evaluations) if m not in e.metrics]
        if lacking:
            report.notes.append(f"{', '.join(lacking)}: no {m!r} column (shown as n/a)")
    kw = _Bootstrap(resamples=resamples, seed=seed)
    # Resamples with a zero baseline mean give infinite changes (reported as such), and
    # constant values a zero-width interval: neither needs a warning.
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)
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
    kw: _Bootstrap,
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
            ib, io_ = _pairs(base, e, base.original, e.original)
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
        report.attack_rows = [
            _attack_row(evaluations[i], names[i], base if i != b else None, attack_detail, kw)
            for i in order
        ]
        for i in order:
            if not evaluations[i].has_attacks:
                report.notes.append(f"{names[i]}: no attacked rows (Table II shows n/a)")


def _attacked_means(e: Evaluation) -> dict[str, float]:
    """sample_id -> the mean Offroad over that sample's attacked variants (finite values only).

    The unit of the Table II statistics: a sample's variants share its scene and its model
    inputs, so resampling them as independent draws would give too narrow intervals.
    """
    off = e.values("offroad")
    sums: dict[str, list[float]] = {}
    for i in np.flatnonzero(~e.original & np.isfinite(off)):
        sums.setdefault(str(e.sample_id[i]), []).append(float(off[i]))
    return {s: float(np.mean(v)) for s, v in sums.items()}


def _attack_row(
    e: Evaluation,
    name: str,
    base: Evaluation | None,
    detail: AttackDetail,
    kw: _Bootstrap,
) -> AttackRow:
    off = e.values("offroad")
    attacked = ~e.original
    means = _attacked_means(e)
    # Pair each sample's original value with the mean of its attacked variants.
    orig_index = _index_by_sample(e, e.original)
    common = [s for s in means if s in orig_index]
    increase = paired_change(
        np.array([off[orig_index[s]] for s in common], dtype=np.float64),
        np.array([means[s] for s in common], dtype=np.float64),
        **kw,
    )
    change = None
    if base is not None:
        # Whole samples are resampled: each sample's attacked value is its mean over the
        # variants, for the baseline and for this model alike.
        base_means = _attacked_means(base)
        paired = [s for s in base_means if s in means]
        change = paired_change(
            np.array([base_means[s] for s in paired], dtype=np.float64),
            np.array([means[s] for s in paired], dtype=np.float64),
            **kw,
        )
    row = AttackRow(
        name=name,
        original=bootstrap_mean(off[e.original], **kw),
        attacked=bootstrap_mean(np.array(list(means.values()), dtype=np.float64), **kw),
        increase=increase,
        change=change,
    )
    if detail != "none":
        labels = np.array(
            [
                k if detail == "kind" else f"{k}:{p:+g}"
                for k, p in zip(e.attack_kind, e.attack_power, strict=True)
            ],
            dtype=object,
        )
        for label in sorted(set(labels[attacked])):
            row.detail[str(label)] = bootstrap_mean(off[attacked & (labels == label)], **kw)
    return row


def _index_by_sample(e: Evaluation, mask: NDArray[np.bool_]) -> dict[str, int]:
    return {str(e.sample_id[i]): int(i) for i in np.flatnonzero(mask)}


# ------------------------------------------------------------------------------ rendering


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return "n/a" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    magnitude = abs(value)
    if magnitude >= 100:
        return f"{value:.1f}"
    if magnitude >= 10:
        return f"{value:.2f}"
    return f"{value:.3f}"


def _fmt_interval(iv: Interval) -> str:
    if not math.isfinite(iv.estimate):
        return "n/a"
    if iv.low == iv.high == iv.estimate:
        return _fmt(iv.estimate)
    return f"{_fmt(iv.estimate)} [{_fmt(iv.low)}, {_fmt(iv.high)}]"


def _fmt_change(iv: Interval | None) -> str:
    if iv is None:
        return "-"
    if not math.isfinite(iv.estimate):
        return "n/a"
    return f"{iv.estimate:+.1f}% [{iv.low:+.1f}, {iv.high:+.1f}]"


@dataclass
class _Section:
    title: str
    header: list[str]
    rows: list[list[str]]


def _sections(report: Report) -> list[_Section]:
    level = f"{100 * report.confidence:g}%"
    groups = [
        ("Table I", [m for m in report.metrics if m in _ALWAYS]),
        ("More metrics", [m for m in report.metrics if m not in _ALWAYS]),
    ]
    out = []
    for title, metrics in groups:
        if not metrics:
            continue
        labels = [COLUMNS[m] for m in metrics]
        out.append(
            _Section(
                f"{title}: mean [{level} bootstrap interval]",
                ["model", "samples", *labels],
                [
                    [r.name, str(r.samples), *(_fmt_interval(r.values[m]) for m in metrics)]
                    for r in report.rows
                ],
            )
        )
        if len(report.rows) > 1:
            out.append(
                _Section(
                    f"{title}: change against {report.baseline}, % [paired {level} interval over "
                    "the samples both evaluated]",
                    ["model", "pairs", *labels],
                    [
                        [r.name, str(r.paired), *(_fmt_change(r.change[m]) for m in metrics)]
                        for r in report.rows[1:]
                    ],
                )
            )
    if report.paper is not None:
        table = TABLE1[report.paper]
        metrics = [m for m in report.metrics if m in next(iter(table.values()))]
        rows = []
        for name, values in table.items():
            ref = table[baseline_of(name)]
            cells = []
            for m in metrics:
                cell = _fmt(values[m])
                if name != baseline_of(name):
                    cell += f" ({100 * (values[m] - ref[m]) / ref[m]:+.0f}%)"
                cells.append(cell)
            rows.append([name, *cells])
        out.append(
            _Section(
                f"The paper's Table I ({report.paper}; change against its own baseline)",
                ["model", *(COLUMNS[m] for m in metrics)],
                rows,
            )
        )
    if report.attack_rows:
        details = sorted({label for r in report.attack_rows for label in r.detail})
        out.append(
            _Section(
                f"Table II: Offroad on original and attacked scenes ({level} intervals)",
                [
                    "model",
                    "original",
                    "attacked",
                    "attacked vs original",
                    f"attacked vs {report.baseline}",
                    *details,
                ],
                [
                    [
                        r.name,
                        _fmt_interval(r.original),
                        _fmt_interval(r.attacked),
                        _fmt_change(r.increase),
                        _fmt_change(r.change),
                        *(_fmt_interval(r.detail[d]) if d in r.detail else "n/a" for d in details),
                    ]
                    for r in report.attack_rows
                ],
            )
        )
        if report.paper is not None:
            out.append(
                _Section(
                    f"The paper's Table II ({report.paper}, Offroad)",
                    [
                        "model",
                        "original",
                        "attacked",
                        "attacked vs original",
                        "attacked vs its baseline",
                    ],
                    [
                        [
                            n,
                            _fmt(o),
                            _fmt(a),
                            f"{100 * (a - o) / o:+.0f}%",
                            _paper_attacked_change(report.paper, n),
                        ]
                        for n, (o, a) in TABLE2[report.paper].items()
                    ],
                )
            )
    return out


def _paper_attacked_change(paper: PaperDataset, name: str) -> str:
    """The paper's attacked Offroad of a row against its own baseline's, in %.

    The paper's abstract quotes the average of such reductions (37%).
    """
    base = baseline_of(name)
    if base == name:
        return "-"
    a, ref = TABLE2[paper][name][1], TABLE2[paper][base][1]
    return f"{100 * (a - ref) / ref:+.0f}%"


def _markdown(report: Report) -> str:
    lines = [f"# Evaluation report (baseline: {report.baseline})", ""]
    for s in _sections(report):
        lines += [f"## {s.title}", "", "| " + " | ".join(s.header) + " |"]
        lines.append("|---|" + "---:|" * (len(s.header) - 1))
        lines += ["| " + " | ".join(r) + " |" for r in s.rows]
        lines.append("")
    if report.notes:
        lines += ["Notes:", "", *(f"- {n}" for n in report.notes), ""]
    return "\n".join(lines)


_TEX_ESCAPES = {"&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#", "$": r"\$", "{": r"\{", "}": r"\}"}


def _tex_escape(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(c, c) for c in text)


def _latex(report: Report) -> str:
    lines = [f"% ontrack report, baseline: {_tex_escape(report.baseline)}"]
    for s in _sections(report):
        lines += [
            f"% {_tex_escape(s.title)}",
            r"\begin{tabular}{l" + "r" * (len(s.header) - 1) + "}",
            r"\toprule",
            " & ".join(_tex_escape(h) for h in s.header) + r" \\",
            r"\midrule",
            *(" & ".join(_tex_escape(c) for c in r) + r" \\" for r in s.rows),
            r"\bottomrule",
            r"\end{tabular}",
            "",
        ]
    lines += [f"% note: {_tex_escape(n)}" for n in report.notes]
    return "\n".join(lines) + "\n"


_CSV_HEADER = (
    "table",
    "model",
    "metric",
    "estimate",
    "low",
    "high",
    "count",
    "change_pct",
    "change_low",
    "change_high",
    "change_count",
)


def _csv(report: Report) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_CSV_HEADER)

    def nums(iv: Interval | None) -> list[object]:
        if iv is None:
            return ["", "", "", ""]
        return [_num(iv.estimate), _num(iv.low), _num(iv.high), iv.count]

    for r in report.rows:
        for m in report.metrics:
            w.writerow(["table1", r.name, m, *nums(r.values[m]), *nums(r.change.get(m))])
    for a in report.attack_rows:
        w.writerow(["table2", a.name, "offroad_original", *nums(a.original), *nums(None)])
        w.writerow(["table2", a.name, "offroad_attacked", *nums(a.attacked), *nums(a.change)])
        w.writerow(["table2", a.name, "attacked_vs_original_pct", *nums(a.increase), *nums(None)])
        for label, iv in a.detail.items():
            w.writerow(["table2", a.name, f"offroad_attacked[{label}]", *nums(iv), *nums(None)])
    if report.paper is not None:
        for name, values in TABLE1[report.paper].items():
            for m, v in values.items():
                w.writerow([f"paper_table1_{report.paper}", name, m, v, "", "", "", *nums(None)])
        if report.attack_rows:
            for name, (o, a_) in TABLE2[report.paper].items():
                for m, v in (("offroad_original", o), ("offroad_attacked", a_)):
                    w.writerow(
                        [f"paper_table2_{report.paper}", name, m, v, "", "", "", *nums(None)]
                    )
    return buf.getvalue()


def _num(value: float) -> object:
    return "" if math.isnan(value) else repr(float(value))


def render(report: Report, format: ReportFormat) -> str:
    """The report as ``"md"`` (Markdown), ``"csv"`` (one row per number) or ``"tex"`` text.

    Raises:
        ValueError: for another format.
    """
    if format == "md":
        return _markdown(report)
    if format == "csv":
        return _csv(report)
    if format == "tex":
        return _latex(report)
    raise ValueError(f"format: expected one of md, csv, tex, got {format!r}")


def _column_chunks(s: _Section, width: int) -> list[list[int]]:
    """Column indices of each console table: the name column, then as many as fit in ``width``.

    A column needs its widest line (intervals are shown below their estimates) plus 3 for the
    borders and padding.
    """

    def need(i: int) -> int:
        lines = [s.header[i], *(line for r in s.rows for line in r[i].split(" ["))]
        return max(len(line) for line in lines) + 4

    first = 1 if len(s.header) < 2 else 2  # the name (and count) columns start every table
    fixed = sum(need(i) for i in range(first)) + 1
    chunks: list[list[int]] = []
    current: list[int] = []
    used = fixed
    for i in range(first, len(s.header)):
        if current and used + need(i) > width:
            chunks.append(current)
            current, used = [], fixed
        current.append(i)
        used += need(i)
    chunks.append(current)
    return [[*range(first), *chunk] for chunk in chunks]


def print_report(report: Report) -> None:
    """Show the report as Rich tables on the console (split in parts on a narrow console)."""
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    console = Console()
    for s in _sections(report):
        chunks = _column_chunks(s, console.width)
        for k, columns in enumerate(chunks):
            title = s.title if len(chunks) == 1 else f"{s.title} ({k + 1}/{len(chunks)})"
            # Text, not markup: brackets in titles and cells are content.
            table = Table(title=Text(title), title_justify="left")
            for i in columns:
                table.add_column(s.header[i], justify="left" if i == 0 else "right", no_wrap=True)
            for r in s.rows:
                table.add_row(
                    *(Text(r[i] if i == 0 else r[i].replace(" [", "\n[")) for i in columns)
                )
            console.print(table)
    for n in report.notes:
        console.print(Text(f"note: {n}"))
