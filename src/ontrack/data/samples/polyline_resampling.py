"""Map polylines resampled every ``spacing`` metres, all polylines of a scene at once.

:func:`resample_polylines` is the world-frame step of the model-input polylines (see
:mod:`ontrack.data.samples`): each polyline becomes points at arc lengths ``0, spacing, ...``
with the unit direction of the segment under each. All polylines go through each array
operation together; only the running sums and the searches run per polyline (a sum over the
concatenation would round differently), so each result is bit for bit what the polyline would
give on its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ontrack.data.scene import BoolArray, FloatArray, IntArray

__all__ = ["resample_polylines"]

#: Per polyline ``(xy (K, 2), unit (K, 2))`` or None (see :func:`resample_polylines`).
Resampled = tuple[FloatArray, FloatArray]


def resample_polylines(
    lines: Sequence[tuple[Any, bool]],
    spacing: float,
    box: tuple[FloatArray, FloatArray] | None = None,
) -> list[Resampled | None]:
    """Points every ``spacing`` metres along each polyline and the unit direction at each.

    Args:
        lines: ``(points, closed)`` per polyline, points ``(N, >=2)`` (extra columns ignored). A
            closed polyline gets its first point appended when its last one differs.
        spacing: distance between samples along each polyline, metres (> 0).
        box: optional ``(lo (2,), hi (2,))``: a polyline whose vertices' bounding box misses
            this box (so every one of its samples does) is left out (None) unresampled.

    Returns:
        Per polyline ``(xy (K, 2), unit (K, 2))``, samples at arc lengths ``0, spacing, ...``
        (an open polyline also at its end), or None for an empty or non-finite polyline, one
        with fewer than two distinct points, or one outside ``box``. Consecutive duplicate
        points are dropped first.
    """
    out: list[Resampled | None] = [None] * len(lines)
    stacked = _StackedLines.of(lines)
    if stacked is None:
        return out
    kept, all_rows = stacked.kept_lines(box)
    closed = np.array([c for _, c in lines], dtype=bool)
    points, line_of = stacked.rows_of(kept, all_rows, closed)
    if len(points) == 0:
        return out
    points, line_of, first = _without_repeats(points, line_of)
    samples = _ArcSamples.along(points, line_of, first, closed, spacing)
    if samples is None:
        return out
    xy, unit = samples.points_and_directions(points)
    at = 0
    for k, r in samples.lines:
        out[k] = (xy[at : at + len(r)], unit[at : at + len(r)])
        at += len(r)
    return out


@dataclass(frozen=True)
class _StackedLines:
    """The x, y rows of all polylines, concatenated.

    Attributes:
        raw: ``(R, 2)`` the rows, polyline after polyline.
        start: ``(L,)`` index of each polyline's first row.
        sizes: ``(L,)`` rows of each polyline.
    """

    raw: FloatArray
    start: IntArray
    sizes: IntArray

    @classmethod
    def of(cls, lines: Sequence[tuple[Any, bool]]) -> _StackedLines | None:
        """The stacked rows of ``lines``, or None when no polyline has a row."""
        arrays = [np.asarray(points, dtype=np.float64)[:, :2] for points, _ in lines]
        sizes = np.array([len(a) for a in arrays], dtype=np.int64)
        if not sizes.any():
            return None
        start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        return cls(np.concatenate(arrays), start, sizes)

    def kept_lines(self, box: tuple[FloatArray, FloatArray] | None) -> tuple[BoolArray, bool]:
        """Which polylines are resampled: non-empty, finite and (given ``box``) meeting it.

        Returns:
            ``(kept (L,), all_rows)``: ``all_rows`` says that every row of every polyline is
            kept (so the rows need no selection).
        """
        nonempty = self.sizes > 0
        all_rows = bool(np.isfinite(self.raw).all())
        if all_rows:
            kept = nonempty
        else:
            finite_rows = np.isfinite(self.raw[:, 0]) & np.isfinite(self.raw[:, 1])
            kept = np.zeros(len(self.sizes), dtype=bool)
            kept[nonempty] = np.logical_and.reduceat(finite_rows, self.start[nonempty])
        if box is not None:
            # (a non-finite polyline's NaN box meets nothing; it is left out either way)
            lo = np.minimum.reduceat(self.raw, self.start[nonempty], axis=0)
            hi = np.maximum.reduceat(self.raw, self.start[nonempty], axis=0)
            meets = np.zeros(len(self.sizes), dtype=bool)
            meets[nonempty] = np.all(lo <= box[1], axis=1) & np.all(hi >= box[0], axis=1)
            kept = kept & meets
            all_rows = all_rows and bool(meets[nonempty].all())
        return kept, all_rows

    def rows_of(
        self, kept: BoolArray, all_rows: bool, closed: BoolArray
    ) -> tuple[FloatArray, IntArray]:
        """The rows of the kept polylines, each closed one followed by its first row again.

        A closed polyline whose last row already equals its first is not closed again.

        Returns:
            ``(points (R', 2), line (R',))``: the rows and the polyline index of each.
        """
        raw, start, sizes = self.raw, self.start, self.sizes
        last = start + sizes - 1
        ends_differ = np.zeros(len(sizes), dtype=bool)
        multi = kept & (sizes > 1)
        ends_differ[multi] = np.any(raw[start[multi]] != raw[last[multi]], axis=1)
        close = closed & multi & ends_differ
        line_of = np.repeat(np.arange(len(sizes)), sizes)
        if all_rows and not close.any():
            return raw, line_of
        take = np.flatnonzero(np.repeat(kept, sizes))
        line_of = line_of[take]
        insert_at = np.searchsorted(take, last[close], side="right")
        take = np.insert(take, insert_at, start[close])
        line_of = np.insert(line_of, insert_at, np.flatnonzero(close))
        return raw[take], line_of


def _without_repeats(
    points: FloatArray, line_of: IntArray
) -> tuple[FloatArray, IntArray, BoolArray]:
    """Drop rows equal to the row before them in their polyline.

    Returns:
        ``(points, line, first)``: the remaining rows, their polyline indices and whether each
        is its polyline's first row.
    """
    first = np.ones(len(points), dtype=bool)
    first[1:] = line_of[1:] != line_of[:-1]
    keep = first.copy()
    keep[1:] |= (points[1:, 0] != points[:-1, 0]) | (points[1:, 1] != points[:-1, 1])
    if not keep.all():
        points, line_of, first = points[keep], line_of[keep], first[keep]
    return points, line_of, first


@dataclass(frozen=True)
class _ArcSamples:
    """Where the samples of every polyline fall, as arc lengths on its segments.

    Attributes:
        lines: per polyline with samples, ``(polyline index, (K,) row of the segment start
            under each of its samples)``, in row order.
        arc: ``(S,)`` arc length of every sample from its polyline's start, all polylines.
        cumulative: ``(R,)`` arc length of every row from its polyline's start.
        segment: ``(R - 1, 2)`` vector from each row to the next.
        length: ``(R - 1,)`` length of each of those vectors.
    """

    lines: list[tuple[int, IntArray]]
    arc: FloatArray
    cumulative: FloatArray
    segment: FloatArray
    length: FloatArray

    @classmethod
    def along(
        cls,
        points: FloatArray,
        line_of: IntArray,
        first: BoolArray,
        closed: BoolArray,
        spacing: float,
    ) -> _ArcSamples | None:
        """Arc lengths ``0, spacing, ...`` on each polyline of two or more rows.

        An open polyline also gets a sample at its end (unless one lies within 1e-9 m of it).
        Returns None when no polyline has two rows.
        """
        starts = np.flatnonzero(first)
        counts = np.diff(np.concatenate([starts, [len(points)]]))
        segment = points[1:] - points[:-1]
        length = np.hypot(segment[:, 0], segment[:, 1])
        cumulative = np.zeros(len(points))
        lines: list[tuple[int, IntArray]] = []
        arcs: list[FloatArray] = []
        for k, a, n in zip(line_of[starts].tolist(), starts.tolist(), counts.tolist(), strict=True):
            if n < 2:
                continue
            cum_k = cumulative[a : a + n]  # (a view: the running sum is written in place)
            cum_k[1:] = np.cumsum(length[a : a + n - 1])
            total = float(cum_k[-1])
            s = np.arange(0.0, total, spacing)
            if not closed[k] and total - s[-1] > 1e-9:
                s = np.concatenate([s, [total]])
            idx = np.minimum(np.maximum(np.searchsorted(cum_k, s, side="right") - 1, 0), n - 2)
            lines.append((k, a + idx))
            arcs.append(s)
        if not lines:
            return None
        return cls(lines, np.concatenate(arcs), cumulative, segment, length)

    def points_and_directions(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(xy (S, 2), unit (S, 2))``: every sample, interpolated on its segment of ``points``."""
        row = np.concatenate([r for _, r in self.lines])
        seg, length = self.segment[row], self.length[row]
        t = (self.arc - self.cumulative[row]) / length
        xy = points[row] + t[:, None] * seg
        unit = seg / length[:, None]
        return xy, unit
