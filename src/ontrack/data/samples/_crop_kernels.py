"""Compiled per-point loops of the map crops (:mod:`~ontrack.data.samples.map_crop`; numba).

A sample's polyline window keeps a few thousand of a scene's resampled map points; as numpy
array operations that is some twenty passes over them, here one loop each. Every value is
computed with the same floating-point operations, in the same order, as the numpy expressions
they replace (numba does not fuse a multiply and an add, nor reorder them, without
``fastmath``), so the samples are bit for bit those of the array version. ``hypot`` and the
sort stay in numpy.

The kernels are compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np

from ontrack.data.scene import BoolArray, Float32Array, FloatArray, IntArray


@numba.njit(cache=True)
def window_points(
    rows: IntArray,
    xy: FloatArray,
    centre_x: float,
    centre_y: float,
    limit_sq: float,
    origin_x: float,
    origin_y: float,
    cos_yaw: float,
    sin_yaw: float,
    ahead: float,
    half: float,
) -> tuple[IntArray, FloatArray, FloatArray]:  # pragma: no cover - numba
    """The rows of ``xy`` inside a sample's polyline window, and their agent-frame coordinates.

    Args:
        rows: ``(R,)`` ascending candidate rows of ``xy``.
        xy: ``(Q, 2)`` the scene's resampled polyline points (world metres).
        centre_x: the window centre (world), with ``centre_y``.
        centre_y: see ``centre_x``.
        limit_sq: squared radius of the circle around the centre tested first.
        origin_x: the agent frame's origin (world), with ``origin_y``.
        origin_y: see ``origin_x``.
        cos_yaw: cosine of the agent frame's yaw, with ``sin_yaw``.
        sin_yaw: see ``cos_yaw``.
        ahead: the window centre's distance ahead of the origin along +x (agent frame).
        half: the window's half side.

    Returns:
        ``(rows (K,), x (K,), y (K,))``: the rows within the circle whose agent-frame point
        ``(x, y)`` has ``|x - ahead| <= half`` and ``|y| <= half``, in ascending order.
    """
    n = len(rows)
    kept = np.empty(n, dtype=np.int64)
    out_x = np.empty(n, dtype=np.float64)
    out_y = np.empty(n, dtype=np.float64)
    k = 0
    for i in range(n):
        r = rows[i]
        dx = xy[r, 0] - centre_x
        dy = xy[r, 1] - centre_y
        if dx * dx + dy * dy <= limit_sq:
            vx = xy[r, 0] - origin_x
            vy = xy[r, 1] - origin_y
            x = cos_yaw * vx + sin_yaw * vy
            y = -sin_yaw * vx + cos_yaw * vy
            if abs(x - ahead) <= half and abs(y) <= half:
                kept[k] = r
                out_x[k] = x
                out_y[k] = y
                k += 1
    return kept[:k], out_x[:k], out_y[:k]


@numba.njit(cache=True)
def split_pieces(
    rows: IntArray, polyline_id: IntArray, piece_points: int
) -> tuple[IntArray, IntArray, IntArray]:  # pragma: no cover - numba
    """Cut kept rows into pieces of at most ``piece_points`` consecutive points of one polyline.

    A run starts where the polyline changes or rows were cut away (``rows[i] != rows[i-1] + 1``);
    each run is split every ``piece_points`` points.

    Returns:
        ``(piece (K,), slot (K,), piece_starts (P,))``: each point's piece and position in it,
        and the first point of every piece.
    """
    n = len(rows)
    piece = np.empty(n, dtype=np.int64)
    slot = np.empty(n, dtype=np.int64)
    starts = np.empty(n, dtype=np.int64)
    p = -1
    offset = 0
    for i in range(n):
        if i == 0 or rows[i] - rows[i - 1] != 1 or polyline_id[rows[i]] != polyline_id[rows[i - 1]]:
            offset = 0
        else:
            offset += 1
        if offset % piece_points == 0:
            p += 1
            starts[p] = i
        piece[i] = p
        slot[i] = offset % piece_points
    return piece, slot, starts[: p + 1]


@numba.njit(cache=True)
def fill_pieces(
    rank: IntArray,
    piece: IntArray,
    slot: IntArray,
    rows: IntArray,
    x: FloatArray,
    y: FloatArray,
    direction: FloatArray,
    polyline_type: IntArray,
    cos_yaw: float,
    sin_yaw: float,
    position_out: Float32Array,
    direction_out: Float32Array,
    type_out: IntArray,
    valid_out: BoolArray,
) -> None:  # pragma: no cover - numba
    """Write every point of a kept piece (``rank[piece] >= 0``) into its slot of the outputs.

    Directions ``direction`` ``(Q, 2)`` (world) are rotated into the agent frame; outputs are
    ``(L, S, 2)`` float32 positions and directions, ``(L,)`` types and ``(L, S)`` validity.
    """
    for i in range(len(rows)):
        r = rank[piece[i]]
        if r < 0:
            continue
        s = slot[i]
        row = rows[i]
        dx = direction[row, 0]
        dy = direction[row, 1]
        position_out[r, s, 0] = x[i]
        position_out[r, s, 1] = y[i]
        direction_out[r, s, 0] = cos_yaw * dx + sin_yaw * dy
        direction_out[r, s, 1] = -sin_yaw * dx + cos_yaw * dy
        valid_out[r, s] = True
        type_out[r] = polyline_type[row]


@numba.njit(cache=True)
def offsets_from(
    rows: IntArray, xy: FloatArray, origin_x: float, origin_y: float
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - numba
    """``xy[rows] - origin`` as two ``(R,)`` columns."""
    n = len(rows)
    dx = np.empty(n, dtype=np.float64)
    dy = np.empty(n, dtype=np.float64)
    for i in range(n):
        dx[i] = xy[rows[i], 0] - origin_x
        dy[i] = xy[rows[i], 1] - origin_y
    return dx, dy


@numba.njit(cache=True)
def kept_points(
    rows: IntArray,
    keep: BoolArray,
    dx: FloatArray,
    dy: FloatArray,
    polyline_id: IntArray,
    cos_yaw: float,
    sin_yaw: float,
) -> tuple[IntArray, Float32Array, IntArray]:  # pragma: no cover - numba
    """The kept rows, their offsets rotated into the agent frame (float32), and their runs.

    A run starts where the polyline changes or rows were cut away; runs count from 0.

    Returns:
        ``(rows (K,), xy (K, 2) float32, run (K,))``.
    """
    n = 0
    for i in range(len(rows)):
        n += keep[i]
    kept = np.empty(n, dtype=np.int64)
    xy = np.empty((n, 2), dtype=np.float32)
    run = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(len(rows)):
        if not keep[i]:
            continue
        r = rows[i]
        kept[k] = r
        xy[k, 0] = cos_yaw * dx[i] + sin_yaw * dy[i]
        xy[k, 1] = -sin_yaw * dx[i] + cos_yaw * dy[i]
        if k == 0:
            run[k] = 0
        elif r - kept[k - 1] != 1 or polyline_id[r] != polyline_id[kept[k - 1]]:
            run[k] = run[k - 1] + 1
        else:
            run[k] = run[k - 1]
        k += 1
    return kept, xy, run


@numba.njit(cache=True)
def segments_within(
    rows: IntArray,
    start: FloatArray,
    end: FloatArray,
    point_x: float,
    point_y: float,
    limit_sq: float,
) -> IntArray:  # pragma: no cover - numba
    """The rows whose segment ``start -> end`` has squared distance ``<= limit_sq`` to a point.

    The squared distance is computed with the operations of
    :func:`~ontrack.geometry.segments.squared_distance_xy`, in its order (a zero-length segment
    is its point).
    """
    kept = np.empty(len(rows), dtype=np.int64)
    k = 0
    for i in range(len(rows)):
        r = rows[i]
        ax = start[r, 0]
        ay = start[r, 1]
        dx = end[r, 0] - ax
        dy = end[r, 1] - ay
        length_sq = dx * dx + dy * dy
        inverse = 1.0 / length_sq if length_sq > 0 else 0.0
        wx = point_x - ax
        wy = point_y - ay
        t = min(max((wx * dx + wy * dy) * inverse, 0.0), 1.0)
        cx = wx - t * dx
        cy = wy - t * dy
        if cx * cx + cy * cy <= limit_sq:
            kept[k] = r
            k += 1
    return kept[:k]


@numba.njit(cache=True)
def boxes_meet_square(
    start: FloatArray, end: FloatArray, reach: float
) -> IntArray:  # pragma: no cover - numba
    """Indices of the segments ``start -> end`` (``(E, 2)``) whose box meets ``[-reach, reach]^2``.

    A segment left out lies farther than ``reach`` from the origin along x or y.
    """
    kept = np.empty(len(start), dtype=np.int64)
    k = 0
    for i in range(len(start)):
        lo_x = min(start[i, 0], end[i, 0])
        hi_x = max(start[i, 0], end[i, 0])
        lo_y = min(start[i, 1], end[i, 1])
        hi_y = max(start[i, 1], end[i, 1])
        if lo_x <= reach and lo_y <= reach and hi_x >= -reach and hi_y >= -reach:
            kept[k] = i
            k += 1
    return kept[:k]
