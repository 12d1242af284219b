"""Map polylines resampled every ``spacing`` metres, all polylines of a scene at once.

:func:`resample_polylines` is the world-frame step of the model-input polylines (see
:mod:`ontrack.data.samples`): each polyline becomes points at arc lengths ``0, spacing, ...``
with the unit direction of the segment under each. All polylines go through each array
operation together; only the running sums and the searches run per polyline (a sum over the
concatenation would round differently), in one compiled loop over all of them
(:mod:`._resampling_kernels`), so each result is bit for bit what the
polyline would give on its own.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ontrack.data.samples import _resampling_kernels
from ontrack.data.scene import BoolArray, FloatArray, IntArray

__all__ = ["resample_polylines", "resample_polylines_in_box"]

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
    found = _arc_samples(lines, spacing, box)
    if found is None:
        return out
    samples, points = found
    xy, unit = samples.interpolated(points, samples.rows)
    at = 0
    for k, r in samples.lines:
        out[k] = (xy[at : at + len(r)], unit[at : at + len(r)])
        at += len(r)
    return out


def resample_polylines_in_box(
    lines: Sequence[tuple[Any, bool]], spacing: float, box: tuple[FloatArray, FloatArray]
) -> list[tuple[int, FloatArray, FloatArray]]:
    """The samples of :func:`resample_polylines` that lie inside ``box``, as runs.

    Only the samples on segments near the box are interpolated (each by the very operations
    :func:`resample_polylines` applies to it, so bit for bit its value), which on a map far
    larger than the box is a small share of them.

    Args:
        lines: as for :func:`resample_polylines`.
        spacing: as for :func:`resample_polylines`.
        box: ``(lo (2,), hi (2,))``; a sample is inside when ``lo <= xy <= hi`` on both axes.

    Returns:
        ``(polyline index, xy (K, 2), unit (K, 2))`` per run of consecutive samples of one
        polyline inside the box, in polyline and then arc-length order (a polyline that leaves
        the box and comes back has several runs; one that never enters it, none).
    """
    lo, hi = box
    # (the box padded for the polylines' boxes too: a sample lies within its vertices' box only
    # up to rounding)
    found = _arc_samples(lines, spacing, (lo - _CANDIDATE_PAD, hi + _CANDIDATE_PAD))
    if found is None:
        return []
    samples, points = found
    # candidates: samples on a segment whose box meets the (padded) box; a sample lies on its
    # segment up to rounding, far below the pad, so no sample inside the box is left out
    seg_lo = np.minimum(points[:-1], points[1:])
    seg_hi = np.maximum(points[:-1], points[1:])
    (lo_x, lo_y), (hi_x, hi_y) = (lo - _CANDIDATE_PAD).tolist(), (hi + _CANDIDATE_PAD).tolist()
    near = (seg_lo[:, 0] <= hi_x) & (seg_lo[:, 1] <= hi_y)
    near &= (seg_hi[:, 0] >= lo_x) & (seg_hi[:, 1] >= lo_y)
    rows = samples.rows
    candidates = np.flatnonzero(near[rows])
    xy, unit = samples.interpolated(points, rows[candidates], candidates)
    inside = (xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1])
    kept = candidates[inside]
    if len(kept) < len(candidates):
        # (np.compress: the rows of a boolean index, far faster on (K, 2) arrays)
        xy, unit = np.compress(inside, xy, axis=0), np.compress(inside, unit, axis=0)
    line = np.repeat([k for k, _ in samples.lines], [len(r) for _, r in samples.lines])[kept]
    breaks = np.flatnonzero((np.diff(kept) != 1) | (line[1:] != line[:-1])) + 1
    bounds = [0, *breaks.tolist(), len(kept)]
    return [(int(line[a]), xy[a:b], unit[a:b]) for a, b in itertools.pairwise(bounds) if b > a]


#: Metres by which the box is padded when choosing the segments whose samples are computed.
_CANDIDATE_PAD = 1.0


def _arc_samples(
    lines: Sequence[tuple[Any, bool]],
    spacing: float,
    box: tuple[FloatArray, FloatArray] | None,
) -> tuple[_ArcSamples, FloatArray] | None:
    """Where the samples of the polylines fall (see :func:`resample_polylines`), and the rows.

    Returns:
        ``(samples, points)``: the samples' segments and arc lengths, and the ``(R, 2)`` rows
        (repeats dropped, closed polylines closed) they lie on; None when no polyline has one.
    """
    stacked = _StackedLines.of(lines)
    if stacked is None:
        return None
    kept, all_rows = stacked.kept_lines(box)
    closed = np.array([c for _, c in lines], dtype=bool)
    points, line_of = stacked.rows_of(kept, all_rows, closed)
    if len(points) == 0:
        return None
    points, line_of, first = _without_repeats(points, line_of)
    samples = _ArcSamples.along(points, line_of, first, closed, spacing)
    if samples is None:
        return None
    return samples, points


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
        points, line_of, first = np.compress(keep, points, axis=0), line_of[keep], first[keep]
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
        rows: ``(S,)`` the row of the segment start under every sample, all polylines (the
            rows of ``lines``, concatenated).
    """

    lines: list[tuple[int, IntArray]]
    arc: FloatArray
    cumulative: FloatArray
    segment: FloatArray
    length: FloatArray
    rows: IntArray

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
        line = line_of[starts]
        row, arc, samples = _resampling_kernels.arc_samples(
            length, starts, counts, ~closed[line], float(spacing), cumulative
        )
        with_samples = np.flatnonzero(samples)
        if len(with_samples) == 0:
            return None
        rows = np.split(row, np.cumsum(samples[with_samples])[:-1])
        lines = list(zip(line[with_samples].tolist(), rows, strict=True))
        return cls(lines, arc, cumulative, segment, length, row)  # (row: the rows, in order)

    def interpolated(
        self, points: FloatArray, row: IntArray, which: IntArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """``(xy (K, 2), unit (K, 2))`` of samples ``which`` (all when None), on their segments.

        Args:
            points: the ``(R, 2)`` rows the samples lie on.
            row: ``(K,)`` the segment start row of each of those samples (``rows[which]``).
            which: ``(K,)`` indices into :attr:`arc`, or None for every sample.
        """
        arc = self.arc if which is None else self.arc[which]
        seg, length = self.segment[row], self.length[row]
        t = (arc - self.cumulative[row]) / length
        xy = points[row] + t[:, None] * seg
        unit = seg / length[:, None]
        return xy, unit
