"""The one progress bar of the library and the command line (Rich, on standard error).

Every long loop (reading a source's files, loading a cache, writing shards, scoring batches)
shows the same line: what it does, a bar, ``done/total``, the elapsed time, and the rate once it
means something: from the second item on, as items per second, or seconds per item when items
take longer than a second each (never ``0.00it/s`` for a single batch). A note (e.g. the
samples found so far) can follow.

Use :func:`progress_bar` for a loop that advances by hand and :func:`track` to wrap an
iterable. Both show nothing when ``show`` is False, and when ``show`` is None unless standard
error is a terminal; a hidden bar costs nothing (Rich is not imported). On a file (a log) a shown
bar writes its final state once, when it closes.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

__all__ = ["ProgressBar", "format_rate", "progress_bar", "track"]

T = TypeVar("T")

#: Items a bar must have done before it shows a rate (one item says nothing about a rate).
MIN_ITEMS_FOR_RATE = 2


def format_rate(items_per_second: float | None, completed: float, unit: str) -> str:
    """The rate text of a bar: ``"12.3 file/s"``, ``"4.2 s/file"``, or ``""`` when not meaningful.

    Args:
        items_per_second: the measured rate (None or 0 when none is known yet).
        completed: items done so far.
        unit: the items' name, singular.

    Returns:
        ``""`` before :data:`MIN_ITEMS_FOR_RATE` items or without a positive rate; items per
        second at one item per second or more (no decimals from 100 on); otherwise seconds per
        item.
    """
    if completed < MIN_ITEMS_FOR_RATE or not items_per_second or items_per_second <= 0:
        return ""
    if items_per_second >= 100:
        return f"{items_per_second:.0f} {unit}/s"
    if items_per_second >= 1:
        return f"{items_per_second:.1f} {unit}/s"
    return f"{1 / items_per_second:.1f} s/{unit}"


class ProgressBar:
    """A running bar (:func:`progress_bar`); a context manager that closes it.

    A hidden bar (``show`` False) accepts the same calls and does nothing.
    """

    def __init__(self, progress: Progress | None, task: TaskID | None) -> None:
        self._progress = progress
        self._task = task

    def advance(self, items: int = 1, *, note: str | None = None) -> None:
        """Count ``items`` more done; ``note`` replaces the text after the bar."""
        if self._progress is None or self._task is None:
            return
        if note is None:
            self._progress.advance(self._task, items)
        else:
            self._progress.update(self._task, advance=items, note=note)

    def close(self) -> None:
        """Stop the bar (its last state stays on the terminal); calling it again does nothing."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def progress_bar(
    description: str, total: int | None = None, *, unit: str = "item", show: bool | None = None
) -> ProgressBar:
    """Start a bar on standard error.

    Args:
        description: what the loop does, e.g. ``"reading ../shared/data"``.
        total: the items there are (None: unknown, the bar pulses).
        unit: the items' name, singular (``"file"``, ``"shard"``, ``"batch"``).
        show: True to show it, False to hide it, None to show it when standard error is a
            terminal.

    Returns:
        The running bar; close it (or use it in a ``with`` block).
    """
    if not (sys.stderr.isatty() if show is None else show):
        return ProgressBar(None, None)
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    progress = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        _rate_column(),
        TextColumn("{task.fields[note]}"),
        console=Console(stderr=True),
    )
    task = progress.add_task(description, total=total, unit=unit, note="")
    progress.start()
    return ProgressBar(progress, task)


def track(
    items: Iterable[T],
    description: str,
    *,
    total: int | None = None,
    unit: str = "item",
    show: bool | None = None,
) -> Iterator[T]:
    """Yield ``items``, advancing a bar (:func:`progress_bar`) after each; closed at the end.

    ``total`` defaults to ``len(items)`` when the iterable has one.
    """
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with progress_bar(description, total, unit=unit, show=show) as bar:
        for item in items:
            yield item
            bar.advance()


def _rate_column() -> Any:
    """A Rich column of the rate (defined here so that a hidden bar never imports Rich)."""
    from rich.progress import ProgressColumn
    from rich.text import Text

    class RateColumn(ProgressColumn):
        """The task's rate (:func:`format_rate`), empty until it is meaningful."""

        def render(self, task: Any) -> Text:
            speed = task.finished_speed or task.speed
            return Text(format_rate(speed, task.completed, task.fields.get("unit", "item")))

    return RateColumn()
