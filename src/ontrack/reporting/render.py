"""A report as text: Markdown, CSV (one row per number, for machines) or LaTeX."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable

from ontrack.reporting._sections import fmt_verdict, sections
from ontrack.reporting.paper import TABLE1, TABLE2
from ontrack.reporting.tables import Report, ReportFormat, ReportRow
from ontrack.scoring.stats import Interval


def _markdown(report: Report) -> str:
    lines = [f"# {report.title or 'Evaluation report'} (baseline: {report.baseline})", ""]
    for s in sections(report):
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
    for s in sections(report):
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
    "against",
    "attack_protocol",
)


def _csv(report: Report) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_CSV_HEADER)
    table2 = report.attack_protocol or ""

    def write(cells: list[object], protocol: str = "") -> None:
        w.writerow([*cells, protocol])

    def nums(iv: Interval | None) -> list[object]:
        if iv is None:
            return ["", "", "", ""]
        return [_num(iv.estimate), _num(iv.low), _num(iv.high), iv.count]

    seeds = report.across_seeds

    def against_of(r: ReportRow) -> str:
        # Across seeds every compared row names its baseline; else all but the first compare
        # with the report's baseline.
        return r.against or ("" if r is report.rows[0] or seeds else report.baseline)

    for r in report.rows:
        against = against_of(r)
        for m in report.metrics:
            write(["table1", r.name, m, *nums(r.values[m]), *nums(r.change.get(m)), against])
        if seeds and r.against is not None:
            for m in report.metrics:
                write(["table1_pooled", r.name, m, *nums(None), *nums(r.pooled.get(m)), against])
    # Table II rows are the Table I rows' order (or none at all).
    for a, r in zip(report.attack_rows, report.rows if report.attack_rows else [], strict=True):
        against = against_of(r)
        write(["table2", a.name, "offroad_original", *nums(a.original), *nums(None), ""], table2)
        write(
            ["table2", a.name, "offroad_attacked", *nums(a.attacked), *nums(a.change), against],
            table2,
        )
        if seeds and a.pooled is not None:
            write(
                [
                    "table2_pooled",
                    a.name,
                    "offroad_attacked",
                    *nums(None),
                    *nums(a.pooled),
                    against,
                ],
                table2,
            )
        write(
            ["table2", a.name, "attacked_vs_original_pct", *nums(a.increase), *nums(None), ""],
            table2,
        )
        for label, iv in a.detail.items():
            cells = ["table2", a.name, f"offroad_attacked[{label}]", *nums(iv), *nums(None), ""]
            write(cells, table2)
    _csv_worst_case(report, write, nums, table2)
    for c in report.checks:
        label = f"{c.check.metric} ({c.check.target()}): {fmt_verdict(c)}"
        write(["check", c.name, label, *nums(None), *nums(c.change), c.against])
    if report.paper is not None:
        for name, values in TABLE1[report.paper].items():
            for m, v in values.items():
                write([f"paper_table1_{report.paper}", name, m, v, "", "", "", *nums(None), ""])
        if report.attack_rows:
            for name, (o, a_) in TABLE2[report.paper].items():
                for m, v in (("offroad_original", o), ("offroad_attacked", a_)):
                    write(
                        [f"paper_table2_{report.paper}", name, m, v, "", "", "", *nums(None), ""],
                        "paper",
                    )
    return buf.getvalue()


def _csv_worst_case(
    report: Report,
    write: Callable[[list[object], str], None],
    nums: Callable[[Interval | None], list[object]],
    protocol: str,
) -> None:
    """The s-attack Table II rows (``table2_worst``): SOR / HOR original, worst, per kind (%)."""
    for r in report.worst_case_rows:
        against = "" if r.name == report.baseline else report.baseline
        for key, iv in r.original.items():
            write(["table2_worst", r.name, f"{key}_original", *nums(iv), *nums(None), ""], protocol)
        for key, iv in r.worst.items():
            cells = ["table2_worst", r.name, f"{key}_attacked", *nums(iv), *nums(r.change.get(key))]
            write([*cells, against if key in r.change else ""], protocol)
        for kind, values in r.per_kind.items():
            for key, iv in values.items():
                cells = ["table2_worst", r.name, f"{key}_attacked[{kind}]", *nums(iv), *nums(None)]
                write([*cells, ""], protocol)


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
