"""Per-scene index of a point (or segment) array for the per-sample crops: boxes of row chunks.

A scene's map arrays (resampled polyline points, centreline points, boundary edges) are ordered
along their polylines, so every run of :data:`CHUNK_ROWS` consecutive rows covers a small patch
of the map. :class:`ChunkBoxes` stores the bounding box of each such run once per scene; a
sample's crop then asks :meth:`ChunkBoxes.rows_near` for the rows of the chunks whose box meets
its window and applies its exact test to those rows only, instead of to the whole scene.

The rows come back in ascending order, so a crop that keeps the rows passing its test gets the
very rows (in the very order) it would have kept from the whole array: the candidates are a
superset of the rows the test can accept (the caller pads the reach with a margin far above
float64 rounding), and the test is element-wise, so it gives each row the same answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ontrack.data.scene import FloatArray, IntArray

#: Rows per chunk. Map points are 0.5-1 m apart, so a chunk spans ~15-30 m of a polyline: small
#: against the crop windows (100-400 m), and few enough boxes to test per sample.
CHUNK_ROWS = 32

#: Metres added to every crop's reach when asking a :class:`ChunkBoxes` (or a box test) for
#: candidate rows, so that no row the exact test accepts (up to float64 rounding, ~1e-10 m
#: here) is left out.
REACH_MARGIN = 1.0


@dataclass(frozen=True)
class ChunkBoxes:
    """Bounding boxes of the chunks of :data:`CHUNK_ROWS` consecutive rows of an array.

    Attributes:
        lo: ``(K, 2)`` lower corner of each chunk's box (world metres).
        hi: ``(K, 2)`` upper corner.
        num_rows: rows of the indexed array (the last chunk may be short).
    """

    lo: FloatArray
    hi: FloatArray
    num_rows: int

    @classmethod
    def of_points(cls, *points: FloatArray) -> ChunkBoxes:
        """Index rows of one or more aligned ``(N, 2)`` arrays (a row's box covers them all).

        Args:
            points: ``(N, 2)`` arrays with the same ``N``, e.g. segment starts and ends.

        Returns:
            The boxes; no chunk when ``N == 0``.
        """
        n = len(points[0])
        if n == 0:
            empty = np.zeros((0, 2))
            return cls(empty, empty.copy(), 0)
        chunks = -(-n // CHUNK_ROWS)
        lo: FloatArray | None = None
        hi: FloatArray | None = None
        for p in points:
            # (2, chunks, CHUNK_ROWS): each chunk's coordinates contiguous, as the reductions
            # along the last axis want them (far faster than reducing the (N, 2) rows in place)
            columns = np.empty((2, chunks * CHUNK_ROWS))
            a = np.asarray(p, dtype=np.float64)[:, :2]
            columns[:, :n] = a.T
            columns[:, n:] = a[-1][:, None]  # the last row repeated: it changes no box
            blocks = columns.reshape(2, chunks, CHUNK_ROWS)
            # fmin / fmax skip NaN rows (which no crop test accepts) instead of spreading them
            p_lo, p_hi = np.fmin.reduce(blocks, axis=2).T, np.fmax.reduce(blocks, axis=2).T
            lo = p_lo if lo is None else np.fmin(lo, p_lo)
            hi = p_hi if hi is None else np.fmax(hi, p_hi)
        assert lo is not None and hi is not None
        return cls(np.ascontiguousarray(lo), np.ascontiguousarray(hi), n)

    def rows_near(self, centre: FloatArray, reach: float) -> IntArray:
        """Ascending rows of the chunks whose box meets the square ``centre +- reach``.

        Every row with a coordinate within ``reach`` of ``centre`` along both axes (in
        particular every row within Euclidean distance ``reach``) is among them.
        """
        lo, hi = centre - reach, centre + reach
        meets = (self.lo[:, 0] <= hi[0]) & (self.lo[:, 1] <= hi[1])
        meets &= (self.hi[:, 0] >= lo[0]) & (self.hi[:, 1] >= lo[1])
        chunks = np.flatnonzero(meets)
        rows: IntArray = (chunks[:, None] * CHUNK_ROWS + np.arange(CHUNK_ROWS)).ravel()
        if len(chunks) and chunks[-1] == len(self.lo) - 1:
            rows = rows[rows < self.num_rows]
        return rows
