"""A report as titled tables of text: what Markdown, LaTeX and the console show alike.

Numbers are formatted here once: means with their interval (``1.234 [1.1, 1.3]``), changes in
percent (``-12.3% [-20.1, -4.5]``), ``n/a`` for an undefined number, ``-`` for none.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from ontrack.reporting.paper import TABLE1, TABLE1_METRICS, TABLE2, PaperDataset, baseline_of
from ontrack.reporting.tables import COLUMNS, CheckResult, Report
from ontrack.scoring.stats import Interval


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
    if iv.count < 2 or iv.low == iv.high == iv.estimate:
        return _fmt(iv.estimate)
    return f"{_fmt(iv.estimate)} [{_fmt(iv.low)}, {_fmt(iv.high)}]"


def _fmt_change(iv: Interval | None) -> str:
    if iv is None:
        return "-"
    if not math.isfinite(iv.estimate):
        return "n/a"
    if iv.count < 2:  # one seed (or one pair): no interval exists, none is shown
        return f"{iv.estimate:+.1f}%"
    return f"{iv.estimate:+.1f}% [{iv.low:+.1f}, {iv.high:+.1f}]"


@dataclass
class Section:
    """One table: its title, column headers and rows of cells (as many cells as headers)."""

    title: str
    header: list[str]
    rows: list[list[str]]


def fmt_verdict(result: CheckResult) -> str:
    """A check's outcome: ``PASS``, ``FAIL`` or ``n/a``."""
    return "n/a" if result.passed is None else ("PASS" if result.passed else "FAIL")


def _metric_groups(metrics: Sequence[str]) -> list[tuple[str, list[str], list[str]]]:
    """The paper's Table I columns, then the rest ("More metrics"), each in report order.

    Returns:
        (title, metrics, column labels) of each group that has metrics.
    """
    groups = [
        ("Table I", [m for m in metrics if m in TABLE1_METRICS]),
        ("More metrics", [m for m in metrics if m not in TABLE1_METRICS]),
    ]
    return [(title, group, [COLUMNS[m] for m in group]) for title, group in groups if group]


def _seed_metric_sections(
    report: Report, title: str, metrics: list[str], labels: list[str]
) -> list[Section]:
    """One metric group across seeds: the means, and the changes per seed and pooled."""
    level = _level(report)
    out = [
        Section(
            f"{title}: mean across seeds [{level} Student-t interval across seeds]",
            ["model", "seeds", "samples", *labels],
            [
                [
                    r.name,
                    str(r.seeds),
                    str(r.samples),
                    *(_fmt_interval(r.values[m]) for m in metrics),
                ]
                for r in report.rows
            ],
        )
    ]
    compared = [r for r in report.rows if r.against is not None]
    if not compared:
        return out
    out.append(
        Section(
            f"{title}: change against its baseline, %: mean of the per-seed paired "
            f"changes [{level} Student-t interval across seeds]",
            ["model", "seeds", "against", *labels],
            [
                [
                    r.name,
                    str(next(iter(r.change.values())).count if r.change else 0),
                    r.against or "",
                    *(_fmt_change(r.change[m]) for m in metrics),
                ]
                for r in compared
            ],
        )
    )
    out.append(
        Section(
            f"{title}: change against its baseline, % [paired {level} bootstrap over the "
            "(seed, sample) pairs both evaluated, pooled over seeds]",
            ["model", "pairs", "against", *labels],
            [
                [
                    r.name,
                    str(r.paired),
                    r.against or "",
                    *(_fmt_change(r.pooled[m]) for m in metrics),
                ]
                for r in compared
            ],
        )
    )
    return out


def _seed_attack_section(report: Report) -> Section:
    """Table II across seeds."""
    level = _level(report)
    return Section(
        f"Table II{_protocol(report)}: Offroad on original and attacked scenes, mean across "
        f"seeds [{level} "
        "Student-t interval across seeds; pooled: paired bootstrap over (seed, sample)]",
        [
            "model",
            "against",
            "original",
            "attacked",
            "attacked vs original",
            "attacked vs its baseline",
            "(pooled)",
        ],
        [
            [
                a.name,
                r.against or "-",
                _fmt_interval(a.original),
                _fmt_interval(a.attacked),
                _fmt_change(a.increase),
                _fmt_change(a.change),
                _fmt_change(a.pooled),
            ]
            for a, r in zip(report.attack_rows, report.rows, strict=True)
        ],
    )


def _checks_section(report: Report) -> Section:
    """The acceptance checks with their verdicts."""
    return Section(
        "Acceptance checks (change against its baseline, %: mean of per-seed changes "
        f"[{_level(report)} interval across seeds])",
        ["model", "against", "metric", "change", "target", "result"],
        [
            [
                c.name,
                c.against or "-",
                COLUMNS.get(c.check.metric, "Offroad (attacked)"),
                _fmt_change(c.change),
                c.check.target(),
                fmt_verdict(c),
            ]
            for c in report.checks
        ],
    )


def _seed_sections(report: Report) -> list[Section]:
    """The sections of a report across seeds (:func:`build_seed_report`)."""
    out = []
    for title, metrics, labels in _metric_groups(report.metrics):
        out += _seed_metric_sections(report, title, metrics, labels)
    if report.attack_rows:
        out.append(_seed_attack_section(report))
    if report.checks:
        out.append(_checks_section(report))
    return out


def _metric_sections(
    report: Report, title: str, metrics: list[str], labels: list[str]
) -> list[Section]:
    """One metric group of a report of evaluations: the means and the paired changes."""
    level = _level(report)
    out = [
        Section(
            f"{title}: mean [{level} bootstrap interval]",
            ["model", "samples", *labels],
            [
                [r.name, str(r.samples), *(_fmt_interval(r.values[m]) for m in metrics)]
                for r in report.rows
            ],
        )
    ]
    if len(report.rows) > 1:
        out.append(
            Section(
                f"{title}: change against {report.baseline}, % [paired {level} interval over "
                "the samples both evaluated]",
                ["model", "pairs", *labels],
                [
                    [r.name, str(r.paired), *(_fmt_change(r.change[m]) for m in metrics)]
                    for r in report.rows[1:]
                ],
            )
        )
    return out


def _paper_table1_section(report: Report, paper: PaperDataset) -> Section:
    """The paper's Table I for the dataset, each row's change against its own baseline."""
    table = TABLE1[paper]
    metrics = [m for m in report.metrics if m in next(iter(table.values()))]
    rows = []
    for name, values in table.items():
        ref = table[baseline_of(name)]
        cells = []
        for m in metrics:
            cell = _fmt(values[m])
            if name != baseline_of(name):
                cell += f" ({_paper_change(values[m], ref[m])})"
            cells.append(cell)
        rows.append([name, *cells])
    return Section(
        f"The paper's Table I ({paper}; change against its own baseline)",
        ["model", *(COLUMNS[m] for m in metrics)],
        rows,
    )


def _attack_section(report: Report) -> Section:
    """Table II of a report of evaluations, with the per-kind or per-variant details."""
    details = sorted({label for r in report.attack_rows for label in r.detail})
    return Section(
        f"Table II{_protocol(report)}: Offroad on original and attacked scenes "
        f"({_level(report)} intervals)",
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


def _worst_case_section(report: Report) -> Section:
    """The s-attack protocol's Table II: SOR / HOR worst case over powers per scene, in %."""
    kinds = list(dict.fromkeys(k for r in report.worst_case_rows for k in r.per_kind))
    keys = ("sor", "hor")

    def cells(values: dict[str, Interval]) -> list[str]:
        return [_fmt_interval(values[k]) if k in values else "n/a" for k in keys]

    return Section(
        f"Table II{_protocol(report)}: SOR / HOR of the most probable mode, %, per-scene worst "
        f"case over powers, mean over scenes ({_level(report)} intervals)",
        [
            "model",
            "SOR original",
            "HOR original",
            "SOR attacked",
            "HOR attacked",
            f"SOR vs {report.baseline}",
            f"HOR vs {report.baseline}",
            *(f"{key.upper()} {kind}" for kind in kinds for key in keys),
        ],
        [
            [
                r.name,
                *cells(r.original),
                *cells(r.worst),
                *(_fmt_change(r.change.get(k)) for k in keys),
                *(c for kind in kinds for c in cells(r.per_kind.get(kind, {}))),
            ]
            for r in report.worst_case_rows
        ],
    )


def _paper_table2_section(paper: PaperDataset) -> Section:
    """The paper's Table II (Offroad) for the dataset."""
    return Section(
        f"The paper's Table II ({paper}, Offroad; paper protocol)",
        ["model", "original", "attacked", "attacked vs original", "attacked vs its baseline"],
        [
            [n, _fmt(o), _fmt(a), _paper_change(a, o), _paper_attacked_change(paper, n)]
            for n, (o, a) in TABLE2[paper].items()
        ],
    )


def sections(report: Report) -> list[Section]:
    """The tables of a report, in the order they are shown."""
    if report.across_seeds:
        return _seed_sections(report)
    out = []
    for title, metrics, labels in _metric_groups(report.metrics):
        out += _metric_sections(report, title, metrics, labels)
    if report.paper is not None:
        out.append(_paper_table1_section(report, report.paper))
    if report.attack_rows:
        out.append(_attack_section(report))
        if report.worst_case_rows:
            out.append(_worst_case_section(report))
        if report.paper is not None:
            out.append(_paper_table2_section(report.paper))
    return out


def _paper_attacked_change(paper: PaperDataset, name: str) -> str:
    """The paper's attacked Offroad of a row against its own baseline's, in %.

    The paper's abstract quotes the average of such reductions (37%).
    """
    base = baseline_of(name)
    if base == name:
        return "-"
    return _paper_change(TABLE2[paper][name][1], TABLE2[paper][base][1])


def _paper_change(value: float, reference: float) -> str:
    """A change of the paper's numbers, in whole percent (``"-44%"``): they have two digits."""
    return f"{100 * (value - reference) / reference:+.0f}%"


def _protocol(report: Report) -> str:
    """`` (faithful protocol)``: what the attack warped, next to every Table II title."""
    return "" if report.attack_protocol is None else f" ({report.attack_protocol} protocol)"


def _level(report: Report) -> str:
    """The report's confidence level as text: ``"95%"``."""
    return f"{100 * report.confidence:g}%"
