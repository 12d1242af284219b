"""A report on the console, as Rich tables (split in parts on a narrow console)."""

from __future__ import annotations

from ontrack.reporting._sections import Section, sections
from ontrack.reporting.tables import Report


def _column_chunks(s: Section, width: int) -> list[list[int]]:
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
    for s in sections(report):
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
