"""Point and polyline helpers shared by the readers: repeated points, headings, resampling.

Conventions (the README's "Conventions"): metres, yaw = ``atan2(dy, dx)`` wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ontrack.data.scene import FloatArray
from ontrack.geometry.frames import wrap_angle
from ontrack.maps.centerlines import polyline_directions

__all__ = [
    "DUP_EPS",
    "centerline_with_yaw",
    "centerlines_with_yaw",
    "drop_repeated_points",
    "midpoint_centerline",
    "polyline_yaw",
    "resample_polyline",
    "step_lengths",
]

#: Points closer than this (metres) are treated as repeated points.
DUP_EPS = 1e-6


def drop_repeated_points(xy: FloatArray, eps: float = DUP_EPS) -> FloatArray:
    """Remove consecutive points closer than ``eps`` (keeps the first of each run).

    Args:
        xy: ``(N, D)`` points (only the first two columns are compared).
        eps: distance threshold in metres.

    Returns:
        ``(M, D)`` with ``M <= N``; an empty input stays empty.
    """
    if len(xy) < 2:
        return xy
    step = step_lengths(xy[:, :2])
    keep = np.concatenate([[True], step > eps])
    return np.asarray(xy[keep], dtype=np.float64)


def step_lengths(xy: FloatArray) -> FloatArray:
    """``(N - 1,)`` lengths of the steps between consecutive rows of ``(N, 2)`` points.

    ``np.linalg.norm(np.diff(xy, axis=0), axis=1)`` bit for bit (the norm of a 2-vector is the
    square root of one sum of two squares), without its general reduction along a short axis.
    """
    d = np.diff(xy, axis=0)
    return np.asarray(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]), dtype=np.float64)


def polyline_yaw(xy: FloatArray) -> FloatArray:
    """Heading of a polyline at each of its points.

    Point ``i`` takes the direction of the segment leaving it, ``atan2(y[i+1]-y[i], x[i+1]-x[i])``;
    the last point takes the direction of the segment arriving at it. Zero-length segments must
    have been removed first (:func:`drop_repeated_points`); a single point has no direction.

    Args:
        xy: ``(N, 2)`` points, ``N >= 2``.

    Returns:
        ``(N,)`` yaw in (-pi, pi].

    Raises:
        ValueError: if ``N < 2``.
    """
    if len(xy) < 2:
        raise ValueError(f"a polyline needs at least 2 points for a heading, got {len(xy)}")
    return wrap_angle(polyline_directions(np.asarray(xy, dtype=np.float64)[:, :2]))


def centerline_with_yaw(xy: FloatArray) -> FloatArray | None:
    """Turn a centreline polyline into ``(N, 3)`` rows of (x, y, yaw).

    Only the x and y columns of the input are used (a third column, whether elevation or a stored
    heading, is ignored and the yaw recomputed from the geometry by :func:`polyline_yaw`).
    Consecutive repeated points are dropped first.

    Args:
        xy: ``(N, 2)`` or ``(N, 3)`` points.

    Returns:
        ``(M, 3)`` float64, or None when fewer than two distinct points remain.
    """
    return centerlines_with_yaw([xy])[0]


def centerlines_with_yaw(lines: Sequence[FloatArray]) -> list[FloatArray | None]:
    """:func:`centerline_with_yaw` of every polyline, bit for bit, with shared array operations.

    A map carries hundreds of centrelines of some tens of points; the repeated points, segment
    headings and wrapping of all of them are computed on their concatenation (each value by the
    same element-wise operations as for the polyline alone). A polyline that keeps a zero-length
    segment (possible only below the :data:`DUP_EPS` threshold's rounding) takes the per-polyline
    rule of :func:`polyline_yaw`.

    Args:
        lines: ``(N_i, 2+)`` points per polyline.

    Returns:
        Per polyline ``(M_i, 3)`` float64 rows (views of one array), or None when fewer than two
        distinct points remain.
    """
    out: list[FloatArray | None] = [None] * len(lines)
    arrays = [np.asarray(xy, dtype=np.float64)[:, :2] for xy in lines]
    sizes = np.array([len(a) for a in arrays], dtype=np.int64)
    if sizes.sum() == 0:
        return out
    raw = np.concatenate(arrays)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    keep = np.ones(len(raw), dtype=bool)
    keep[1:] = step_lengths(raw) > DUP_EPS
    keep[starts[sizes > 0]] = True  # (drop_repeated_points keeps a polyline's first point)
    counts = np.bincount(np.repeat(np.arange(len(arrays)), sizes)[keep], minlength=len(arrays))
    pts = np.compress(keep, raw, axis=0)  # (raw[keep], far faster on (N, 2) rows)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    step = np.diff(pts, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    # each point takes the segment leaving it; a polyline's last point the one arriving at it
    segment = np.arange(len(pts))
    lines_kept = np.flatnonzero(counts >= 2)
    segment[first[lines_kept] + counts[lines_kept] - 1] -= 1
    yaw = wrap_angle(heading[np.minimum(segment, len(heading) - 1)]) if len(heading) else None
    rows = np.empty((len(pts), 3))
    rows[:, :2] = pts
    a_kept, n_kept = first[lines_kept], counts[lines_kept]
    # the polylines whose every segment moves take the shared yaws, all at once
    still = np.concatenate([[0], np.cumsum((step[:, 0] == 0) & (step[:, 1] == 0))])
    moves = still[a_kept + n_kept - 1] == still[a_kept]
    if yaw is not None:
        shared = np.repeat(moves, n_kept)
        at = np.repeat(a_kept - np.cumsum(n_kept) + n_kept, n_kept) + np.arange(n_kept.sum())
        rows[at[shared], 2] = yaw[at[shared]]
    for k, a, n, fine in zip(
        lines_kept.tolist(), a_kept.tolist(), n_kept.tolist(), moves.tolist(), strict=True
    ):
        if yaw is None or not fine:
            rows[a : a + n, 2] = polyline_yaw(pts[a : a + n])
        out[k] = rows[a : a + n]
    return out


def resample_polyline(xy: FloatArray, num: int) -> FloatArray:
    """Resample a polyline at ``num`` points equally spaced in arc length.

    The first and last points are kept exactly; intermediate points are linear interpolations on
    the original segments (so corners may be cut by at most one resampling step).

    Args:
        xy: ``(N, D)`` points, ``N >= 1``.
        num: number of output points, ``>= 2``.

    Returns:
        ``(num, D)`` float64. A polyline of zero length gives ``num`` copies of its first point.
    """
    pts = np.asarray(xy, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if len(pts) < 2 or s[-1] <= 0.0:
        return np.repeat(pts[:1], num, axis=0)
    t = np.linspace(0.0, s[-1], num)
    cols = [np.interp(t, s, pts[:, k]) for k in range(pts.shape[1])]
    return np.column_stack(cols)


def midpoint_centerline(left: FloatArray, right: FloatArray, spacing: float = 1.0) -> FloatArray:
    """Centreline of a lane from its left and right boundaries.

    Rule: both boundaries (oriented in the driving direction, as Argoverse 2 stores them) are
    resampled to the same number ``n`` of points equally spaced in *normalised* arc length
    (fractions ``0, 1/(n-1), ..., 1`` of each boundary's own length), and the centreline is the
    pointwise average. ``n = max(2, ceil(max(len_left, len_right) / spacing) + 1)``, so the
    centreline has roughly ``spacing`` metres between points. Pairing by arc-length fraction
    rather than by index makes the result independent of how densely each boundary was digitised.

    Args:
        left: ``(N, 2+)`` left boundary.
        right: ``(M, 2+)`` right boundary.
        spacing: target point spacing in metres.

    Returns:
        ``(n, 2)`` centreline points (x, y).
    """
    lengths = [
        float(np.linalg.norm(np.diff(np.asarray(b, dtype=np.float64)[:, :2], axis=0), axis=1).sum())
        for b in (left, right)
    ]
    n = max(2, math.ceil(max(lengths) / spacing) + 1)
    lr = resample_polyline(np.asarray(left, dtype=np.float64)[:, :2], n)
    rr = resample_polyline(np.asarray(right, dtype=np.float64)[:, :2], n)
    return np.asarray(0.5 * (lr + rr), dtype=np.float64)
