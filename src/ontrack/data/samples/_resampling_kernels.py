"""The compiled per-polyline loop of the map resampling (:mod:`.polyline_resampling`).

A scene's map has hundreds of polylines; their running arc lengths, sample arc lengths and
segment searches were a handful of small numpy calls per polyline. Here they are one loop over
all polylines, with the same floating-point operations in the same order as those calls:
``np.cumsum`` adds left to right, ``np.arange(0.0, total, spacing)`` has
``ceil(total / spacing)`` values ``0.0 + i * spacing``, and a search to the right counts the
arc lengths at or below a value (numba neither fuses a multiply and an add nor reorders them
without ``fastmath``), so every value is bit for bit the numpy one.

Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ontrack.data.scene import BoolArray, FloatArray, IntArray


@numba.njit(cache=True)
def arc_samples(
    length: FloatArray,
    starts: IntArray,
    counts: IntArray,
    open_line: BoolArray,
    spacing: float,
    cumulative: FloatArray,
) -> tuple[IntArray, FloatArray, IntArray]:  # pragma: no cover - numba
    """Samples every ``spacing`` metres along each polyline of two or more rows.

    Args:
        length: ``(R - 1,)`` length of the segment from each row to the next.
        starts: ``(L,)`` first row of each polyline.
        counts: ``(L,)`` rows of each polyline.
        open_line: ``(L,)`` whether the polyline is open (it also gets a sample at its end,
            unless one lies within 1e-9 m of it).
        spacing: metres between samples (> 0).
        cumulative: ``(R,)`` zeros; written with each row's arc length from its polyline's
            start.

    Returns:
        ``(row (S,), arc (S,), samples (L,))``: the segment start row under each sample (the
        last segment for samples at or past the end), each sample's arc length, and each
        polyline's number of samples (0 below two rows).
    """
    lines = len(starts)
    totals = np.zeros(lines)
    grid = np.zeros(lines, dtype=np.int64)
    samples = np.zeros(lines, dtype=np.int64)
    for j in range(lines):
        a, n = starts[j], counts[j]
        if n < 2:
            continue
        run = length[a]
        cumulative[a + 1] = run
        for i in range(1, n - 1):
            run = run + length[a + i]
            cumulative[a + 1 + i] = run
        totals[j] = run
        grid[j] = max(math.ceil((run - 0.0) / spacing), 0)
        last = 0.0 + (grid[j] - 1) * spacing  # the grid's last value
        samples[j] = grid[j] + (1 if open_line[j] and run - last > 1e-9 else 0)
    row = np.empty(samples.sum(), dtype=np.int64)
    arc = np.empty(samples.sum())
    at = 0
    for j in range(lines):
        a, n = starts[j], counts[j]
        p = 0  # arc lengths of the polyline's rows at or below the sample's
        for i in range(samples[j]):
            s = 0.0 + i * spacing if i < grid[j] else totals[j]
            while p < n and cumulative[a + p] <= s:
                p += 1
            arc[at] = s
            row[at] = a + min(max(p - 1, 0), n - 2)
            at += 1
    return row, arc, samples
