"""Compiled CPU backend of the nearest-element search and of the signed distance (numba).

Same contract as :func:`ontrack.geometry.nearest_elements` for its two built-in cost
models (Euclidean distance, and distance plus :class:`~ontrack.geometry.HeadingTerm`), and
the same culling idea as the torch backend, but fused into one kernel per scene so that no pair
list is ever materialised and every scene's data stays in one core's cache:

1. Index: every valid segment is cut into pieces no longer than :data:`PIECE_LENGTH` (the
   distance to a segment is the minimum over its pieces, so this is exact; long edges would
   otherwise make loose boxes). Pieces are sorted along a Z-order curve of their midpoints (a
   counting sort on a ``2^k x 2^k`` grid, linear time) and an implicit ``FANOUT``-ary tree is laid
   over the sorted positions: leaf ``j`` holds positions ``[8j, 8j + 8)``, node ``j`` of level
   ``l + 1`` holds nodes ``[8j, 8j + 8)`` of level ``l``; every node stores the box of its pieces.
2. Query: points are taken in blocks of ``block`` consecutive indices (consecutive points of a
   trajectory are neighbours). For a block with bounding ball ``(c, r)`` (and, with a heading
   term, the arc that encloses its headings), every piece ``q`` has bounds
   ``lower_q <= cost(p, q) <= upper_q`` for all points ``p`` of the block, and
   ``U = min_q upper_q`` bounds each point's minimum, so only pieces with ``lower_q <= U`` can
   win. The tree is pruned level by level with the same test on box distances (``U`` also takes
   the boxes' far distances and the previous block's winner), and the surviving pieces are
   evaluated exactly against every point of the block.

Arithmetic is float64 whatever the input dtype, so the result is the minimiser for the input
coordinates up to float64 rounding. Memory: outputs plus, per thread, the index of the scene it
works on (:func:`workspace_bytes`); nothing grows with points x segments.

Threads: the kernels are serial, release the GIL and take a range of scenes; a call splits its
scenes over ``torch.get_num_threads()`` threads (the caller's thread and a small pool that is
re-created after a fork, so DataLoader workers are safe). numba's own parallel layers are not
used: the fork-safe one costs ~0.1 ms per call and the OpenMP one aborts on fork. The first call
in a fresh environment compiles the kernels (about 10 s per loss and dtype); they are cached on
disk afterwards (about 0.3 s to load).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numba
import numpy as np
import torch
from torch import Tensor

FANOUT = 8
#: Longest piece, metres, that a segment is cut into for the index.
PIECE_LENGTH = 4.0
_MAX_PIECES_PER_SEGMENT = 256
_MAX_GRID_BITS = 7
#: Points per block (consecutive indices): larger blocks share more culling work, smaller ones
#: evaluate fewer pairs; the heading model has more candidates per block.
_BLOCK = 16
_HEADING_BLOCK = 8
#: 8-byte words held per piece: table 6, edge id 1, key 1, boxes ~1, and the query's candidate
#: id, bound, 6 copied columns and cost 9.
_WORDS_PER_PIECE = 18

_POOL: ThreadPoolExecutor | None = None
_POOL_OWNER = (0, 0)
#: Chunks of scenes per thread in :func:`_over_scenes`.
_CHUNKS_PER_THREAD = 4


@numba.njit(cache=True, inline="always")
def _spread(v: int) -> int:  # pragma: no cover - numba
    """Insert a zero bit between the low 8 bits of ``v``."""
    v &= 0xFF
    v = (v | (v << 4)) & 0x0F0F
    v = (v | (v << 2)) & 0x3333
    v = (v | (v << 1)) & 0x5555
    return v


@numba.njit(cache=True, inline="always")
def _wrap(angle: float) -> float:  # pragma: no cover - numba
    """Scalar :func:`ontrack.geometry.frames.wrap_angle`: radians to (-pi, pi]."""
    if -math.pi < angle <= math.pi:
        return angle
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


@numba.njit(cache=True, inline="always")
def _wrap_near(angle: float) -> float:  # pragma: no cover - numba
    """:func:`_wrap` for angles in ``[-3 pi, 3 pi]`` (sums of wrapped angles), no division."""
    if angle > math.pi:
        return angle - 2.0 * math.pi
    if angle < -math.pi:
        return angle + 2.0 * math.pi
    return angle


@numba.njit(cache=True, inline="always")
def _pieces_of(length: float) -> int:  # pragma: no cover - numba
    return min(max(math.ceil(length / PIECE_LENGTH), 1), _MAX_PIECES_PER_SEGMENT)


@numba.njit(cache=True, inline="always")
def _distance_sq(table: np.ndarray, q: int, x: float, y: float) -> float:
    # pragma: no cover - numba
    dx = table[q, 2]
    dy = table[q, 3]
    wx = x - table[q, 0]
    wy = y - table[q, 1]
    t = min(max((wx * dx + wy * dy) * table[q, 4], 0.0), 1.0)
    cx = wx - t * dx
    cy = wy - t * dy
    return float(cx * cx + cy * cy)


@numba.njit(cache=True, inline="always")
def _cost(
    table: np.ndarray,
    q: int,
    x: float,
    y: float,
    heading: float,
    has_heading: bool,
    heading_model: bool,
    dead_zone: float,
    margin: float,
) -> float:  # pragma: no cover - numba
    """Cost of piece ``q`` for a point: squared distance, or the heading model's cost."""
    squared = _distance_sq(table, q, x, y)
    if not heading_model:
        return squared
    cost = max(math.sqrt(squared) - dead_zone, 0.0)
    if has_heading:
        cost += max(abs(_wrap_near(table[q, 5] - heading)) - margin, 0.0)
    return cost


@numba.njit(cache=True, inline="always")
def _arc_bounds(
    centre: float,
    width: float,
    arc: float,
    arc_width: float,
    margin: float,
    any_defined: bool,
    any_undefined: bool,
) -> tuple[float, float]:  # pragma: no cover - numba
    """Bounds of ``max(|wrap(theta - gamma)| - margin, 0)`` over two arcs of angles.

    ``theta`` within ``width`` of ``centre`` (a tree node), ``gamma`` within ``arc_width`` of
    ``arc`` (the block's defined headings); points without heading pay 0, hence the flags.
    """
    if not any_defined:
        return 0.0, 0.0
    gap = abs(_wrap_near(centre - arc))
    spread = width + arc_width
    high = max(min(gap + spread, math.pi) - margin, 0.0)
    low = 0.0 if any_undefined else max(gap - spread - margin, 0.0)
    return low, high


@numba.njit(cache=True, inline="always")
def _box_gaps(boxes: np.ndarray, row: int, x: float, y: float) -> tuple[float, float]:
    # pragma: no cover - numba
    """Squared smallest and largest distance from ``(x, y)`` to a node's box."""
    x0 = boxes[row, 0]
    y0 = boxes[row, 1]
    x1 = boxes[row, 2]
    y1 = boxes[row, 3]
    gap_x = max(x0 - x, 0.0, x - x1)
    gap_y = max(y0 - y, 0.0, y - y1)
    far_x = max(abs(x - x0), abs(x - x1))
    far_y = max(abs(y - y0), abs(y - y1))
    return gap_x * gap_x + gap_y * gap_y, far_x * far_x + far_y * far_y


@numba.njit(cache=True)
def _build_index(
    start: np.ndarray, end: np.ndarray, valid: np.ndarray, heading: np.ndarray, with_heading: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """Index of one scene's segments (``(E, 2)`` starts and ends, ``(E,)`` validity, heading).

    Returns ``table`` ``(Q, 6)`` sorted pieces (ax, ay, dx, dy, 1/|d|^2 or 0, heading),
    ``edge`` ``(Q,)`` the segment of each piece, ``boxes`` ``(nodes, 6)`` (x0, y0, x1, y1 and,
    ``with_heading``, the centre and half-width of an arc enclosing the pieces' headings) and
    the tree's level sizes and offsets (leaves first).
    """
    E = valid.shape[0]
    # Pass 1: piece count and the extent of the segments (which holds every piece midpoint).
    n = 0
    low_x = np.inf
    low_y = np.inf
    high_x = -np.inf
    high_y = -np.inf
    for e in range(E):
        if valid[e]:
            ax = np.float64(start[e, 0])
            ay = np.float64(start[e, 1])
            bx = np.float64(end[e, 0])
            by = np.float64(end[e, 1])
            n += _pieces_of(math.sqrt((bx - ax) ** 2 + (by - ay) ** 2))
            low_x = min(low_x, ax, bx)
            low_y = min(low_y, ay, by)
            high_x = max(high_x, ax, bx)
            high_y = max(high_y, ay, by)
    bits = 0
    while bits < _MAX_GRID_BITS and (1 << (2 * bits)) < n:
        bits += 1
    cells = 1 << bits
    scale_x = cells / max(high_x - low_x, 1e-9)
    scale_y = cells / max(high_y - low_y, 1e-9)
    # Pass 2: Z-order key of every piece's midpoint, counted per key (a stable counting sort).
    keys = np.empty(n, np.int64)
    starts = np.zeros(cells * cells + 1, np.int64)
    q = 0
    for e in range(E):
        if not valid[e]:
            continue
        ax = np.float64(start[e, 0])
        ay = np.float64(start[e, 1])
        dx = np.float64(end[e, 0]) - ax
        dy = np.float64(end[e, 1]) - ay
        k = _pieces_of(math.sqrt(dx * dx + dy * dy))
        step_x = dx / k
        step_y = dy / k
        for i in range(k):
            qx = min(int((ax + step_x * (i + 0.5) - low_x) * scale_x), cells - 1)
            qy = min(int((ay + step_y * (i + 0.5) - low_y) * scale_y), cells - 1)
            keys[q] = _spread(qx) | (_spread(qy) << 1)
            starts[keys[q] + 1] += 1
            q += 1
    for key in range(cells * cells):
        starts[key + 1] += starts[key]
    # Pass 3: write every piece at its sorted position.
    table = np.empty((n, 6), np.float64)
    edge = np.empty(n, np.int64)
    q = 0
    for e in range(E):
        if not valid[e]:
            continue
        ax = np.float64(start[e, 0])
        ay = np.float64(start[e, 1])
        dx = np.float64(end[e, 0]) - ax
        dy = np.float64(end[e, 1]) - ay
        yaw = _wrap(np.float64(heading[e]))
        length_sq = dx * dx + dy * dy
        k = _pieces_of(math.sqrt(length_sq))
        # All pieces of a segment are equal: one division per segment, none per piece.
        px = dx / k
        py = dy / k
        inverse = k * k / length_sq if length_sq > 0.0 else 0.0
        for i in range(k):
            pos = starts[keys[q]]
            starts[keys[q]] += 1
            table[pos, 0] = ax + px * i
            table[pos, 1] = ay + py * i
            table[pos, 2] = px
            table[pos, 3] = py
            table[pos, 4] = inverse
            table[pos, 5] = yaw
            edge[pos] = e
            q += 1

    levels = 1
    size = -(-max(n, 1) // FANOUT)
    while size > 1:
        size = -(-size // FANOUT)
        levels += 1
    level_sizes = np.empty(levels, np.int64)
    level_offsets = np.zeros(levels, np.int64)
    size = -(-max(n, 1) // FANOUT)
    for level in range(levels):
        level_sizes[level] = size
        if level + 1 < levels:
            level_offsets[level + 1] = level_offsets[level] + size
        size = -(-size // FANOUT)
    boxes = np.zeros((level_offsets[-1] + level_sizes[-1], 6), np.float64)
    for leaf in range(level_sizes[0]):
        x0 = np.inf
        y0 = np.inf
        x1 = -np.inf
        y1 = -np.inf
        for q in range(leaf * FANOUT, min(leaf * FANOUT + FANOUT, n)):
            ax = table[q, 0]
            ay = table[q, 1]
            x0 = min(x0, ax, ax + table[q, 2])
            y0 = min(y0, ay, ay + table[q, 3])
            x1 = max(x1, ax, ax + table[q, 2])
            y1 = max(y1, ay, ay + table[q, 3])
        boxes[leaf, 0] = x0
        boxes[leaf, 1] = y0
        boxes[leaf, 2] = x1
        boxes[leaf, 3] = y1
    for level in range(1, levels):
        below = level_offsets[level - 1]
        for node in range(level_sizes[level]):
            row = level_offsets[level] + node
            boxes[row, 0] = np.inf
            boxes[row, 1] = np.inf
            boxes[row, 2] = -np.inf
            boxes[row, 3] = -np.inf
            first = node * FANOUT
            for child in range(first, min(first + FANOUT, level_sizes[level - 1])):
                boxes[row, 0] = min(boxes[row, 0], boxes[below + child, 0])
                boxes[row, 1] = min(boxes[row, 1], boxes[below + child, 1])
                boxes[row, 2] = max(boxes[row, 2], boxes[below + child, 2])
                boxes[row, 3] = max(boxes[row, 3], boxes[below + child, 3])
    if with_heading:
        # Heading arc of every node, from the contiguous run of pieces it covers.
        span = FANOUT
        for level in range(levels):
            for node in range(level_sizes[level]):
                first = node * span
                if first >= n:
                    continue
                reference = table[first, 5]
                low = 0.0
                high = 0.0
                for q in range(first, min(first + span, n)):
                    offset = _wrap_near(table[q, 5] - reference)
                    low = min(low, offset)
                    high = max(high, offset)
                row = level_offsets[level] + node
                boxes[row, 4] = _wrap_near(reference + 0.5 * (low + high))
                boxes[row, 5] = 0.5 * (high - low)
            span *= FANOUT
    return table, edge, boxes, level_sizes, level_offsets


#: Index positions on each side of the previous winner that :func:`_zero_near` tries.
_ZERO_REACH = 2


@numba.njit(cache=True, inline="always")
def _zero_near(
    table: np.ndarray,
    warm: int,
    x: float,
    y: float,
    heading: float,
    has_heading: bool,
    dead_zone: float,
    margin: float,
) -> int:  # pragma: no cover - numba
    """A piece near ``warm`` in the index whose heading-model cost is zero, or -1.

    Tries ``warm`` and the ``_ZERO_REACH`` positions on each side: pieces next to each other in
    the index are near each other in the plane.
    """
    n = table.shape[0]
    for offset in range(2 * _ZERO_REACH + 1):
        # warm, warm + 1, warm - 1, warm + 2, ...
        q = warm + (offset + 1) // 2 * (1 if offset % 2 else -1)
        if (
            0 <= q < n
            and _cost(table, q, x, y, heading, has_heading, True, dead_zone, margin) <= 0.0
        ):
            return q
    return -1


@numba.njit(cache=True)
def _query_scene(
    points: np.ndarray,
    point_valid: np.ndarray,
    point_heading: np.ndarray,
    point_defined: np.ndarray,
    table: np.ndarray,
    edge: np.ndarray,
    boxes: np.ndarray,
    level_sizes: np.ndarray,
    level_offsets: np.ndarray,
    heading_model: bool,
    dead_zone: float,
    margin: float,
    block: int,
    out_index: np.ndarray,
    out_found: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Minimiser for every point of one scene (``(P, 2)`` points), see the module docstring.

    ``U`` is kept as a cost; where no heading term is involved distances are compared squared.
    """
    P = point_valid.shape[0]
    n = table.shape[0]
    levels = level_sizes.shape[0]
    zone = dead_zone if heading_model else 0.0
    frontier = np.empty(level_sizes[0], np.int64)
    survivors = np.empty(level_sizes[0], np.int64)
    near_sq = np.empty(level_sizes[0], np.float64)
    candidates = np.empty(n, np.int64)
    lower = np.empty(n, np.float64)
    # The surviving pieces, copied contiguously (one column each) so the pair loop vectorises.
    columns = np.empty((6, n), np.float64)
    costs = np.empty(n, np.float64)
    xs = np.empty(block, np.float64)
    ys = np.empty(block, np.float64)
    hs = np.empty(block, np.float64)
    hd = np.empty(block, np.bool_)
    ids = np.empty(block, np.int64)
    warm = -1
    for first_point in range(0, P, block):
        k = 0
        for i in range(first_point, min(first_point + block, P)):
            if not point_valid[i]:
                continue
            x = np.float64(points[i, 0])
            y = np.float64(points[i, 1])
            h = _wrap(np.float64(point_heading[i])) if heading_model else 0.0
            defined = heading_model and point_defined[i]
            if heading_model and warm >= 0:
                # A zero cost is a minimum: try the previous winner and its neighbours along
                # the index first (a point moving along a lane usually stays within the dead
                # zone of one of them); only points without such a zero are searched.
                q = _zero_near(table, warm, x, y, h, defined, zone, margin)
                if q >= 0:
                    out_index[i] = edge[q]
                    out_found[i] = True
                    warm = q
                    continue
            xs[k] = x
            ys[k] = y
            hs[k] = h
            hd[k] = defined
            ids[k] = i
            k += 1
        if k == 0:
            continue
        x0 = xs[0]
        x1 = xs[0]
        y0 = ys[0]
        y1 = ys[0]
        for j in range(k):
            x0 = min(x0, xs[j])
            x1 = max(x1, xs[j])
            y0 = min(y0, ys[j])
            y1 = max(y1, ys[j])
        cx = 0.5 * (x0 + x1)
        cy = 0.5 * (y0 + y1)
        radius_sq = 0.0
        for j in range(k):
            radius_sq = max(radius_sq, (xs[j] - cx) ** 2 + (ys[j] - cy) ** 2)
        radius = math.sqrt(radius_sq)
        arc = 0.0
        arc_width = 0.0
        any_defined = False
        any_undefined = False
        if heading_model:
            # Enclosing arc: offsets from the first heading, in [-pi, pi], span [low, high].
            low = 0.0
            high = 0.0
            for j in range(k):
                if not hd[j]:
                    any_undefined = True
                    continue
                if not any_defined:
                    arc = hs[j]
                    any_defined = True
                offset = _wrap_near(hs[j] - arc)
                low = min(low, offset)
                high = max(high, offset)
            arc = _wrap_near(arc + 0.5 * (low + high))
            arc_width = 0.5 * (high - low)
        tolerance = 1e-9 * (1.0 + abs(cx) + abs(cy) + radius)

        bound = np.inf
        if warm >= 0:
            reach = math.sqrt(_distance_sq(table, warm, cx, cy)) + radius
            _, yaw_high = _arc_bounds(
                table[warm, 5], 0.0, arc, arc_width, margin, any_defined, any_undefined
            )
            bound = max(reach - zone, 0.0) + yaw_high
        size = 1
        frontier[0] = 0
        for level in range(levels - 1, 0, -1):
            child_offset = level_offsets[level - 1]
            child_count = level_sizes[level - 1]
            kept = 0
            far_min = np.inf
            for f in range(size):
                first = frontier[f] * FANOUT
                for child in range(first, min(first + FANOUT, child_count)):
                    row = child_offset + child
                    near, far = _box_gaps(boxes, row, cx, cy)
                    if not far < np.inf:
                        continue
                    if heading_model:
                        yaw_low, yaw_high = _arc_bounds(
                            boxes[row, 4],
                            boxes[row, 5],
                            arc,
                            arc_width,
                            margin,
                            any_defined,
                            any_undefined,
                        )
                        high = max(math.sqrt(far) + radius - zone, 0.0) + yaw_high
                        bound = min(bound, high)
                        near = max(math.sqrt(near) - radius - zone, 0.0) + yaw_low
                    else:
                        far_min = min(far_min, far)
                    survivors[kept] = child
                    near_sq[kept] = near
                    kept += 1
            # A node can hold a winner iff its lower bound is <= U (squared test without heading).
            if heading_model:
                threshold = bound + tolerance
            else:
                if far_min < np.inf:
                    bound = min(bound, math.sqrt(far_min) + radius)
                threshold = (bound + radius + tolerance) ** 2
            size = 0
            for f in range(kept):
                if near_sq[f] <= threshold:
                    frontier[size] = survivors[f]
                    size += 1
        kept = 0
        centre_min = np.inf
        for f in range(size):
            first = frontier[f] * FANOUT
            for q in range(first, min(first + FANOUT, n)):
                centre_sq = _distance_sq(table, q, cx, cy)
                candidates[kept] = q
                if heading_model:
                    centre = math.sqrt(centre_sq)
                    yaw_low, yaw_high = _arc_bounds(
                        table[q, 5], 0.0, arc, arc_width, margin, any_defined, any_undefined
                    )
                    bound = min(bound, max(centre + radius - zone, 0.0) + yaw_high)
                    lower[kept] = max(centre - radius - zone, 0.0) + yaw_low
                else:
                    centre_min = min(centre_min, centre_sq)
                    lower[kept] = centre_sq
                kept += 1
        if heading_model:
            threshold = bound + tolerance
        else:
            bound = min(bound, math.sqrt(centre_min) + radius)
            threshold = (bound + radius + tolerance) ** 2
        chosen = 0
        for c in range(kept):
            if lower[c] <= threshold:
                q = candidates[c]
                candidates[chosen] = q
                for column in range(6):
                    columns[column, chosen] = table[q, column]
                chosen += 1
        ax = columns[0, :chosen]
        ay = columns[1, :chosen]
        dx = columns[2, :chosen]
        dy = columns[3, :chosen]
        inverse = columns[4, :chosen]
        yaw = columns[5, :chosen]
        for j in range(k):
            x = xs[j]
            y = ys[j]
            # Start from the previous point's winner: a valid upper bound, often optimal.
            best_q = warm
            best = np.inf
            if warm >= 0:
                best = _cost(table, warm, x, y, hs[j], hd[j], heading_model, zone, margin)
            if heading_model:
                # Costs are >= 0: the first zero is the winner the full scan would keep (it takes
                # strictly smaller costs only), so the scan stops there; most points on a lane
                # have a zero cost.
                c = 0
                while best > 0.0 and c < chosen:
                    wx = x - ax[c]
                    wy = y - ay[c]
                    t = min(max((wx * dx[c] + wy * dy[c]) * inverse[c], 0.0), 1.0)
                    ex = wx - t * dx[c]
                    ey = wy - t * dy[c]
                    cost = max(math.sqrt(ex * ex + ey * ey) - zone, 0.0)
                    if hd[j]:
                        cost += max(abs(_wrap_near(yaw[c] - hs[j])) - margin, 0.0)
                    if cost < best:
                        best = cost
                        best_q = candidates[c]
                    c += 1
            else:
                for c in range(chosen):
                    wx = x - ax[c]
                    wy = y - ay[c]
                    t = min(max((wx * dx[c] + wy * dy[c]) * inverse[c], 0.0), 1.0)
                    ex = wx - t * dx[c]
                    ey = wy - t * dy[c]
                    costs[c] = ex * ex + ey * ey
                for c in range(chosen):
                    if costs[c] < best:
                        best = costs[c]
                        best_q = candidates[c]
            if best_q >= 0:
                out_index[ids[j]] = edge[best_q]
                out_found[ids[j]] = True
                warm = best_q


@numba.njit(cache=True, inline="always")
def _masked_bounds(
    points: np.ndarray, valid: np.ndarray
) -> tuple[float, float, float, float, int]:  # pragma: no cover - numba
    """``(x0, y0, x1, y1, count)``: the box of the valid rows of ``points`` (inf if none)."""
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    count = 0
    for i in range(valid.shape[0]):
        if valid[i]:
            x = np.float64(points[i, 0])
            y = np.float64(points[i, 1])
            x0 = min(x0, x)
            y0 = min(y0, y)
            x1 = max(x1, x)
            y1 = max(y1, y)
            count += 1
    return x0, y0, x1, y1, count


@numba.njit(cache=True)
def _reachable(
    points: np.ndarray,
    point_valid: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    seg_valid: np.ndarray,
    heading_model: bool,
    dead_zone: float,
    margin: float,
) -> np.ndarray:  # pragma: no cover - numba
    """The valid segments that can be some point's minimiser (``seg_valid`` when all can).

    Exact: with ``s*`` the segment nearest to the centre of the points' bounding box and ``r``
    the largest distance from a point to ``s*``, every point's minimum is at most ``U = r``
    (distance model) or ``max(r - dead_zone, 0) + max(pi - margin, 0)`` (heading model: the
    heading term never exceeds that). A segment whose box is farther than ``U`` (plus the dead
    zone) from the points' box costs more than ``U`` for every point, so it never wins.
    """
    x0, y0, x1, y1, _ = _masked_bounds(points, point_valid)
    if not x0 <= x1:
        return seg_valid
    cx = 0.5 * (x0 + x1)
    cy = 0.5 * (y0 + y1)
    nearest = -1
    nearest_sq = np.inf
    for e in range(seg_valid.shape[0]):
        if seg_valid[e]:
            d = _point_segment_sq(cx, cy, start, end, e)
            if d < nearest_sq:
                nearest_sq = d
                nearest = e
    if nearest < 0:
        return seg_valid
    reach_sq = 0.0
    for i in range(point_valid.shape[0]):
        if point_valid[i]:
            x = np.float64(points[i, 0])
            y = np.float64(points[i, 1])
            reach_sq = max(reach_sq, _point_segment_sq(x, y, start, end, nearest))
    reach = math.sqrt(reach_sq)
    if heading_model:
        limit = max(reach - dead_zone, 0.0) + max(math.pi - margin, 0.0) + dead_zone
    else:
        limit = reach
    limit += 1e-9 * (1.0 + abs(cx) + abs(cy) + reach)
    limit_sq = limit * limit
    keep = seg_valid.copy()
    dropped = 0
    for e in range(seg_valid.shape[0]):
        if not seg_valid[e]:
            continue
        ax = np.float64(start[e, 0])
        ay = np.float64(start[e, 1])
        bx = np.float64(end[e, 0])
        by = np.float64(end[e, 1])
        gap_x = max(min(ax, bx) - x1, 0.0, x0 - max(ax, bx))
        gap_y = max(min(ay, by) - y1, 0.0, y0 - max(ay, by))
        if gap_x * gap_x + gap_y * gap_y > limit_sq:
            keep[e] = False
            dropped += 1
    return keep if dropped else seg_valid


@numba.njit(cache=True, inline="always")
def _segment_offset(
    x: float, y: float, start: np.ndarray, end: np.ndarray, e: int
) -> tuple[float, float]:  # pragma: no cover - numba
    """``(x, y)`` minus its nearest point on segment ``e`` of ``start`` / ``end`` (float64).

    A zero-length segment is its start point.
    """
    ax = np.float64(start[e, 0])
    ay = np.float64(start[e, 1])
    dx = np.float64(end[e, 0]) - ax
    dy = np.float64(end[e, 1]) - ay
    length_sq = dx * dx + dy * dy
    t = 0.0
    if length_sq > 0.0:
        t = min(max(((x - ax) * dx + (y - ay) * dy) / length_sq, 0.0), 1.0)
    return x - (ax + t * dx), y - (ay + t * dy)


@numba.njit(cache=True, inline="always")
def _point_segment_sq(
    x: float, y: float, start: np.ndarray, end: np.ndarray, e: int
) -> float:  # pragma: no cover - numba
    """Squared distance from ``(x, y)`` to segment ``e`` of ``start`` / ``end`` (float64)."""
    wx, wy = _segment_offset(x, y, start, end, e)
    return wx * wx + wy * wy


@numba.njit(cache=True)
def _nearest_in_scene(
    points: np.ndarray,
    point_valid: np.ndarray,
    point_heading: np.ndarray,
    point_defined: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    seg_valid: np.ndarray,
    seg_heading: np.ndarray,
    heading_model: bool,
    dead_zone: float,
    margin: float,
    out_index: np.ndarray,
    out_found: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Index one scene's segments and find every point's minimiser (``out_found`` preset).

    Only the segments that can win for some point are indexed (:func:`_reachable`): the index
    is the largest cost of a call, and a map often reaches far beyond the points queried.
    """
    reachable = _reachable(
        points, point_valid, start, end, seg_valid, heading_model, dead_zone, margin
    )
    table, edge, boxes, level_sizes, level_offsets = _build_index(
        start, end, reachable, seg_heading, heading_model
    )
    if table.shape[0] == 0:
        return
    _query_scene(
        points,
        point_valid,
        point_heading,
        point_defined,
        table,
        edge,
        boxes,
        level_sizes,
        level_offsets,
        heading_model,
        dead_zone,
        margin,
        _HEADING_BLOCK if heading_model else _BLOCK,
        out_index,
        out_found,
    )


@numba.njit(cache=True, nogil=True)
def _nearest_scenes(
    first: int,
    last: int,
    points: np.ndarray,
    point_valid: np.ndarray,
    point_heading: np.ndarray,
    point_defined: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    seg_valid: np.ndarray,
    seg_heading: np.ndarray,
    heading_model: bool,
    dead_zone: float,
    margin: float,
    out_index: np.ndarray,
    out_found: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Minimiser for every point of scenes ``first .. last - 1``."""
    for b in range(first, last):
        _nearest_in_scene(
            points[b],
            point_valid[b],
            point_heading[b],
            point_defined[b],
            start[b],
            end[b],
            seg_valid[b],
            seg_heading[b],
            heading_model,
            dead_zone,
            margin,
            out_index[b],
            out_found[b],
        )


#: Cell side, metres, of the grid over centreline points (:func:`_point_grid`), at least.
_GRID_CELL = 4.0
#: Most grid cells per indexed point (a sparse map over a wide extent gets larger cells).
_CELLS_PER_POINT = 4


@numba.njit(cache=True)
def _reachable_points(
    points: np.ndarray,
    point_valid: np.ndarray,
    elements: np.ndarray,
    element_valid: np.ndarray,
    dead_zone: float,
    margin: float,
) -> np.ndarray:  # pragma: no cover - numba
    """Ids, ascending, of the valid point elements that can be some point's heading-model minimiser.

    The same set as :func:`_reachable` with ``start = end = elements`` and the heading model
    (its nonzero entries; an empty array when no point is valid, as then nothing is searched),
    in two passes over the elements instead of that function's mask plus the three passes of a
    grid over it: the distance to a point element needs no projection, and the survivors
    (typically a seventh of a scene's centreline points) are listed as they are found.
    """
    x0, y0, x1, y1, _ = _masked_bounds(points, point_valid)
    if not x0 <= x1:
        return np.empty(0, np.int64)
    cx = 0.5 * (x0 + x1)
    cy = 0.5 * (y0 + y1)
    nearest = -1
    nearest_sq = np.inf
    for e in range(element_valid.shape[0]):
        if element_valid[e]:
            wx = cx - np.float64(elements[e, 0])
            wy = cy - np.float64(elements[e, 1])
            d = wx * wx + wy * wy
            if d < nearest_sq:
                nearest_sq = d
                nearest = e
    if nearest < 0:
        return np.empty(0, np.int64)
    nx = np.float64(elements[nearest, 0])
    ny = np.float64(elements[nearest, 1])
    reach_sq = 0.0
    for i in range(point_valid.shape[0]):
        if point_valid[i]:
            wx = np.float64(points[i, 0]) - nx
            wy = np.float64(points[i, 1]) - ny
            reach_sq = max(reach_sq, wx * wx + wy * wy)
    reach = math.sqrt(reach_sq)
    # The limit of :func:`_reachable`'s heading model, term for term (the same rounding).
    limit = max(reach - dead_zone, 0.0) + max(math.pi - margin, 0.0) + dead_zone
    limit += 1e-9 * (1.0 + abs(cx) + abs(cy) + reach)
    limit_sq = limit * limit
    ids = np.empty(element_valid.shape[0], np.int64)
    n = 0
    for e in range(element_valid.shape[0]):
        if element_valid[e]:
            ex = np.float64(elements[e, 0])
            ey = np.float64(elements[e, 1])
            gap_x = max(ex - x1, 0.0, x0 - ex)
            gap_y = max(ey - y1, 0.0, y0 - ey)
            if not gap_x * gap_x + gap_y * gap_y > limit_sq:
                ids[n] = e
                n += 1
    return ids[:n]


@numba.njit(cache=True)
def _point_grid(
    elements: np.ndarray, ids: np.ndarray, heading: np.ndarray, cell: float
) -> tuple[np.ndarray, np.ndarray, float, float, float, int, int]:  # pragma: no cover
    """Uniform grid over the element points ``ids`` (ascending), for :func:`_nearest_point_in_grid`.

    Returns ``table`` ``(4, n)`` (rows x, y, wrapped heading, element id; columns sorted by
    cell, one contiguous row per quantity so that a cell's scan vectorises),
    ``cell_start`` ``(nx * ny + 1,)`` (the rows of cell ``j * nx + i``), the grid's lower
    corner, its cell side (at least ``cell``; larger when the extent would need more than
    :data:`_CELLS_PER_POINT` cells per point) and its size ``nx, ny``.
    """
    n = ids.shape[0]
    table = np.empty((4, n), np.float64)
    if n == 0:
        return table, np.zeros(2, np.int64), 0.0, 0.0, 1.0, 1, 1
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for q in range(n):
        x = np.float64(elements[ids[q], 0])
        y = np.float64(elements[ids[q], 1])
        x0 = min(x0, x)
        y0 = min(y0, y)
        x1 = max(x1, x)
        y1 = max(y1, y)
    side = max(cell, 1e-6)
    cap = max(_CELLS_PER_POINT * n, 16)
    while (int((x1 - x0) / side) + 1) * (int((y1 - y0) / side) + 1) > cap:
        side *= 1.5
    nx = int((x1 - x0) / side) + 1
    ny = int((y1 - y0) / side) + 1
    cell_start = np.zeros(nx * ny + 1, np.int64)
    slot = np.empty(n, np.int64)
    for q in range(n):
        e = ids[q]
        i = min(int((np.float64(elements[e, 0]) - x0) / side), nx - 1)
        j = min(int((np.float64(elements[e, 1]) - y0) / side), ny - 1)
        slot[q] = j * nx + i
        cell_start[slot[q] + 1] += 1
    for c in range(nx * ny):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    for q in range(n):
        e = ids[q]
        row = fill[slot[q]]
        fill[slot[q]] += 1
        table[0, row] = np.float64(elements[e, 0])
        table[1, row] = np.float64(elements[e, 1])
        table[2, row] = _wrap(np.float64(heading[e]))
        table[3, row] = e
    return table, cell_start, x0, y0, side, nx, ny


@numba.njit(cache=True, inline="always")
def _point_cost_below(
    table: np.ndarray,
    row: int,
    x: float,
    y: float,
    heading: float,
    defined: bool,
    dead_zone: float,
    margin: float,
    best: float,
) -> float:  # pragma: no cover - numba
    """The heading model's cost of grid row ``row`` for a point when below ``best``, else inf.

    The heading part is checked first and the square root taken only for a possible winner.
    """
    turn = max(abs(_wrap_near(table[2, row] - heading)) - margin, 0.0) if defined else 0.0
    if turn >= best:
        return np.inf
    wx = x - table[0, row]
    wy = y - table[1, row]
    squared = wx * wx + wy * wy
    reach = best - turn + dead_zone
    if squared >= reach * reach:
        return np.inf
    return max(math.sqrt(squared) - dead_zone, 0.0) + turn


@numba.njit(cache=True, inline="always", fastmath={"contract", "reassoc", "nsz", "arcp"})
def _scan_cell(
    table: np.ndarray,
    cell_start: np.ndarray,
    cell: int,
    x: float,
    y: float,
    heading: float,
    defined: bool,
    dead_zone: float,
    margin: float,
    best: float,
    best_row: int,
) -> tuple[float, int]:  # pragma: no cover - numba
    """``(best, best_row)`` after the rows of one cell.

    Every row's cost is computed without early exits (branch-free arithmetic, so the loop
    vectorises); only strictly smaller costs replace the best.
    """
    xs = table[0]
    ys = table[1]
    headings = table[2]
    turning = 1.0 if defined else 0.0
    for row in range(cell_start[cell], cell_start[cell + 1]):
        gap = headings[row] - heading
        gap = gap - 2.0 * math.pi if gap > math.pi else gap
        gap = gap + 2.0 * math.pi if gap < -math.pi else gap
        wx = x - xs[row]
        wy = y - ys[row]
        cost = (
            max(math.sqrt(wx * wx + wy * wy) - dead_zone, 0.0)
            + max(abs(gap) - margin, 0.0) * turning
        )
        if cost < best:
            best = cost
            best_row = row
    return best, best_row


@numba.njit(cache=True)
def _nearest_point_in_grid(
    table: np.ndarray,
    cell_start: np.ndarray,
    x0: float,
    y0: float,
    side: float,
    nx: int,
    ny: int,
    x: float,
    y: float,
    heading: float,
    defined: bool,
    dead_zone: float,
    margin: float,
    warm: int,
    anchor: int,
) -> tuple[int, float]:  # pragma: no cover - numba
    """Grid row of the minimiser of the heading model's cost for one point, and that cost (exact).

    ``warm`` and ``anchor`` (rows, or -1: the previous point's winner and the last zero-cost
    one) are tried first, then the cell of the point (clamped into the grid).
    A better element is nearer than ``best + dead_zone``, so only the cells that meet the square
    of that half-side around the point are scanned, each skipped when its box is farther (the
    bound tightens as ``best`` falls). With no finite cost yet, the cells are searched in square
    rings: ring ``k >= 1`` is at least ``sqrt(gap^2 + ((k - 1) side)^2)`` away, ``gap`` the
    point's distance to the grid. Only strictly smaller costs replace the best, and a zero cost
    ends the search.
    """
    best = np.inf
    best_row = -1
    for row in (warm, anchor):
        if row >= 0:
            cost = _point_cost_below(table, row, x, y, heading, defined, dead_zone, margin, best)
            if cost < best:
                best = cost
                best_row = row
                if best <= 0.0:
                    return best_row, best
    fi = (x - x0) / side
    fj = (y - y0) / side
    ci = min(max(math.floor(fi), 0), nx - 1) if fi == fi else 0
    cj = min(max(math.floor(fj), 0), ny - 1) if fj == fj else 0
    best, best_row = _scan_cell(
        table, cell_start, cj * nx + ci, x, y, heading, defined, dead_zone, margin, best, best_row
    )
    if best <= 0.0:
        return best_row, best
    k = 1
    rings = max(ci, nx - 1 - ci, cj, ny - 1 - cj)
    gap_x = max(x0 - x, 0.0, x - (x0 + nx * side))
    gap_y = max(y0 - y, 0.0, y - (y0 + ny * side))
    gap_sq = gap_x * gap_x + gap_y * gap_y
    while not best < np.inf and k <= rings:
        # No cost yet (an empty neighbourhood): grow rings until one holds an element.
        for j in range(max(cj - k, 0), min(cj + k, ny - 1) + 1):
            step = 1 if j == cj - k or j == cj + k else 2 * k
            for i in range(ci - k, ci + k + 1, step):
                if 0 <= i < nx:
                    best, best_row = _scan_cell(
                        table, cell_start, j * nx + i, x, y, heading, defined, dead_zone,
                        margin, best, best_row,
                    )  # fmt: skip
        ring = k * side
        if best < np.inf and max(math.sqrt(gap_sq + ring * ring) - dead_zone, 0.0) >= best:
            return best_row, best
        k += 1
    if best <= 0.0 or not best < np.inf:
        return best_row, best
    reach = best + dead_zone
    i0 = max(math.floor((x - reach - x0) / side), 0)
    i1 = min(math.floor((x + reach - x0) / side), nx - 1)
    j0 = max(math.floor((y - reach - y0) / side), 0)
    j1 = min(math.floor((y + reach - y0) / side), ny - 1)
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            if (i == ci and j == cj) or (k > 1 and abs(i - ci) < k and abs(j - cj) < k):
                continue  # scanned above
            gx = max(x0 + i * side - x, 0.0, x - (x0 + (i + 1) * side))
            gy = max(y0 + j * side - y, 0.0, y - (y0 + (j + 1) * side))
            reach = best + dead_zone
            if gx * gx + gy * gy < reach * reach:
                best, best_row = _scan_cell(
                    table, cell_start, j * nx + i, x, y, heading, defined, dead_zone, margin,
                    best, best_row,
                )  # fmt: skip
                if best <= 0.0:
                    return best_row, best
    return best_row, best


@numba.njit(cache=True)
def _nearest_points_in_scene(
    points: np.ndarray,
    point_valid: np.ndarray,
    point_heading: np.ndarray,
    point_defined: np.ndarray,
    elements: np.ndarray,
    element_valid: np.ndarray,
    element_heading: np.ndarray,
    dead_zone: float,
    margin: float,
    out_index: np.ndarray,
    out_found: np.ndarray,
    out_cost: np.ndarray,
) -> None:  # pragma: no cover - numba
    """The heading model's minimiser among point elements (centreline points), one scene.

    The same minimum as :func:`_nearest_in_scene` with ``start = end = elements``, from a
    grid (:func:`_point_grid`) over the elements that can win (:func:`_reachable_points`)
    instead of the tree: the direction term's elements are points, and most of its queries end
    at the first zero cost next to the previous point's winner, so a grid's cheap cell test
    beats the tree's bounds. ``out_found`` is preset to False; ``out_cost`` receives the cost
    of each found point's minimiser as the search computed it (0 exactly for a zero cost).
    """
    reachable = _reachable_points(points, point_valid, elements, element_valid, dead_zone, margin)
    table, cell_start, x0, y0, side, nx, ny = _point_grid(
        elements, reachable, element_heading, max(_GRID_CELL, dead_zone)
    )
    if table.shape[1] == 0:
        return
    warm = -1
    anchor = -1
    for i in range(point_valid.shape[0]):
        if not point_valid[i]:
            continue
        warm, cost = _nearest_point_in_grid(
            table,
            cell_start,
            x0,
            y0,
            side,
            nx,
            ny,
            np.float64(points[i, 0]),
            np.float64(points[i, 1]),
            _wrap(np.float64(point_heading[i])),
            bool(point_defined[i]),
            dead_zone,
            margin,
            warm,
            anchor,
        )
        if cost <= 0.0:
            anchor = warm
        out_index[i] = np.int64(table[3, warm])
        out_found[i] = True
        out_cost[i] = cost


def _numpy(tensor: Tensor) -> np.ndarray:
    return tensor.detach().contiguous().numpy()


def _over_scenes(kernel: Callable[..., None], batch: int, *args: Any) -> None:
    """Run ``kernel(first, last, *args)`` over all scenes, split across the torch threads.

    The scenes are cut into chunks (:data:`_CHUNKS_PER_THREAD` per thread) that the threads take
    in turn as each finishes its last, rather than a fixed share per thread: right after a
    parallel torch operation, torch's OpenMP workers keep spinning for milliseconds on the cores
    the pool's threads need, and a fixed share would wait for the slowed thread.
    """
    global _POOL, _POOL_OWNER
    threads = max(1, min(torch.get_num_threads(), batch))
    if threads == 1:
        kernel(0, batch, *args)
        return
    owner = (os.getpid(), threads)
    if _POOL is None or owner != _POOL_OWNER:
        # A pool inherited through fork has no threads: make a new one.
        _POOL = ThreadPoolExecutor(threads - 1, thread_name_prefix="ontrack")
        _POOL_OWNER = owner
    size = -(-batch // (threads * _CHUNKS_PER_THREAD))
    # next() of a shared count is atomic under the GIL, which each chunk's call takes briefly.
    chunks = itertools.count(0, size)

    def work() -> None:
        for first in chunks:
            if first >= batch:
                return
            kernel(first, min(first + size, batch), *args)

    futures = [_POOL.submit(work) for _ in range(1, threads)]
    work()
    for future in futures:
        future.result()


def workspace_bytes(seg_start: Tensor, seg_end: Tensor, seg_mask: Tensor) -> int:
    """Largest transient memory of the compiled search outside the torch allocator.

    Each thread holds the index of one scene at a time; this is the size of the largest, times
    the number of threads.
    """
    length = torch.where(seg_mask, (seg_end - seg_start).norm(dim=-1), 0.0)
    pieces = torch.where(
        seg_mask, (length / PIECE_LENGTH).ceil().clamp(1, _MAX_PIECES_PER_SEGMENT), 0.0
    )
    largest = int(pieces.sum(1).max()) if pieces.numel() else 0
    threads = min(torch.get_num_threads(), max(int(seg_mask.shape[0]), 1))
    return 8 * _WORDS_PER_PIECE * largest * threads


def numba_nearest_elements(
    points: Tensor,
    point_mask: Tensor,
    seg_start: Tensor,
    seg_end: Tensor,
    seg_mask: Tensor,
    *,
    dead_zone: float = 0.0,
    point_heading: Tensor | None = None,
    point_defined: Tensor | None = None,
    segment_heading: Tensor | None = None,
    margin: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """Index of the minimising segment per point; see :mod:`ontrack.geometry._numba_kernels`.

    Args:
        points: ``(B, P, 2)`` CPU tensor, float32 or float64.
        point_mask: ``(B, P)`` bool.
        seg_start: ``(B, E, 2)``, same dtype as ``points``.
        seg_end: ``(B, E, 2)``.
        seg_mask: ``(B, E)`` bool.
        dead_zone: distance free of cost (heading cost model only).
        point_heading: ``(B, P)`` radians; given together with ``point_defined`` and
            ``segment_heading`` it selects the heading cost model.
        point_defined: ``(B, P)`` bool.
        segment_heading: ``(B, E)`` radians.
        margin: free heading deviation, radians.

    Returns:
        ``index`` ``(B, P)`` int64 into ``E`` (0 where not found) and ``found`` ``(B, P)`` bool.
    """
    B, P = point_mask.shape
    E = seg_mask.shape[1]
    index = torch.zeros(B, P, dtype=torch.int64)
    found = torch.zeros(B, P, dtype=torch.bool)
    if B == 0 or P == 0 or E == 0:
        return index, found
    heading_model = point_heading is not None
    if heading_model:
        if point_defined is None or segment_heading is None:
            raise ValueError("point_heading needs point_defined and segment_heading")
        headings = torch.as_tensor(point_heading).to(points.dtype)
        defined = point_defined & point_mask
        seg_heading = segment_heading.to(points.dtype)
    else:
        headings = points.new_zeros(B, P)
        defined = torch.zeros_like(point_mask)
        seg_heading = points.new_zeros(B, E)
    _over_scenes(
        _nearest_scenes,
        B,
        _numpy(points),
        _numpy(point_mask),
        _numpy(headings),
        _numpy(defined),
        _numpy(seg_start),
        _numpy(seg_end),
        _numpy(seg_mask),
        _numpy(seg_heading),
        heading_model,
        float(dead_zone),
        float(margin),
        index.numpy(),
        found.numpy(),
    )
    return index, found


@numba.njit(cache=True)
def _signed_distance_scene(
    points: np.ndarray,
    index: np.ndarray,
    found: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    start_normal: np.ndarray,
    end_normal: np.ndarray,
    distance: np.ndarray,
    gradient: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Signed distance to each point's edge and its gradient, see ``signed_distance_to_edges``."""
    for i in range(found.shape[0]):
        distance[i] = 0.0
        gradient[i, 0] = 0.0
        gradient[i, 1] = 0.0
        if not found[i]:
            continue
        e = index[i]
        x = np.float64(points[i, 0])
        y = np.float64(points[i, 1])
        ax = np.float64(start[e, 0])
        ay = np.float64(start[e, 1])
        dx = np.float64(end[e, 0]) - ax
        dy = np.float64(end[e, 1]) - ay
        wx = x - ax
        wy = y - ay
        length_sq = dx * dx + dy * dy
        t = 0.0
        if length_sq > 0.0:
            t = min(max((wx * dx + wy * dy) / length_sq, 0.0), 1.0)
        if 0.0 < t < 1.0:
            length = math.sqrt(length_sq)
            ux = dx / length
            uy = dy / length
            # Right of the edge (away from the road) is positive; the gradient is that normal.
            distance[i] = uy * wx - ux * wy
            gradient[i, 0] = uy
            gradient[i, 1] = -ux
            continue
        if t <= 0.0:
            vx = wx
            vy = wy
            nx = np.float64(start_normal[e, 0])
            ny = np.float64(start_normal[e, 1])
        else:
            vx = x - np.float64(end[e, 0])
            vy = y - np.float64(end[e, 1])
            nx = np.float64(end_normal[e, 0])
            ny = np.float64(end_normal[e, 1])
        sign = -1.0 if vx * nx + vy * ny < 0.0 else 1.0
        norm = math.sqrt(vx * vx + vy * vy)
        distance[i] = sign * norm
        if norm > 0.0:
            gradient[i, 0] = sign * vx / norm
            gradient[i, 1] = sign * vy / norm


@numba.njit(cache=True)
def _signed_distance_in_scene(
    points: np.ndarray,
    point_valid: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    start_normal: np.ndarray,
    end_normal: np.ndarray,
    edge_valid: np.ndarray,
    out_index: np.ndarray,
    out_found: np.ndarray,
    out_distance: np.ndarray,
    out_gradient: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Nearest edge, signed distance and its gradient for every point of one scene."""
    out_found[:] = False
    _nearest_in_scene(
        points,
        point_valid,
        np.zeros(point_valid.shape[0], np.float64),
        np.zeros(point_valid.shape[0], np.bool_),
        start,
        end,
        edge_valid,
        np.zeros(edge_valid.shape[0], np.float64),
        False,
        0.0,
        0.0,
        out_index,
        out_found,
    )
    _signed_distance_scene(
        points,
        out_index,
        out_found,
        start,
        end,
        start_normal,
        end_normal,
        out_distance,
        out_gradient,
    )


@numba.njit(cache=True, nogil=True)
def _signed_distance_scenes(
    first: int,
    last: int,
    points: np.ndarray,
    point_valid: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    start_normal: np.ndarray,
    end_normal: np.ndarray,
    edge_valid: np.ndarray,
    out_index: np.ndarray,
    out_found: np.ndarray,
    out_distance: np.ndarray,
    out_gradient: np.ndarray,
) -> None:  # pragma: no cover - numba
    """:func:`_signed_distance_in_scene` for scenes ``first .. last - 1``."""
    for b in range(first, last):
        _signed_distance_in_scene(
            points[b],
            point_valid[b],
            start[b],
            end[b],
            start_normal[b],
            end_normal[b],
            edge_valid[b],
            out_index[b],
            out_found[b],
            out_distance[b],
            out_gradient[b],
        )


def numba_signed_distance(
    points: Tensor,
    point_mask: Tensor,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Signed distance to oriented edges with its gradient, computed together on CPU.

    Same contract as :func:`ontrack.geometry.signed_distance.signed_distance_to_edges`.

    Returns:
        ``distance`` ``(B, P)`` (dtype of ``points``), ``gradient`` ``(B, P, 2)`` of the distance
        w.r.t. the points, ``valid`` ``(B, P)`` and ``edge`` ``(B, P)``.
    """
    B, P = point_mask.shape
    index = torch.zeros(B, P, dtype=torch.int64)
    found = torch.zeros(B, P, dtype=torch.bool)
    distance = torch.zeros(B, P, dtype=points.dtype)
    gradient = torch.zeros(B, P, 2, dtype=points.dtype)
    if B and P and start.shape[1]:
        _over_scenes(
            _signed_distance_scenes,
            B,
            _numpy(points),
            _numpy(point_mask),
            _numpy(start),
            _numpy(end),
            _numpy(start_normal),
            _numpy(end_normal),
            _numpy(edge_mask),
            index.numpy(),
            found.numpy(),
            distance.numpy(),
            gradient.numpy(),
        )
    return distance, gradient, found, index


@numba.njit(cache=True, nogil=True)
def _hinge_sums_scenes(
    first: int,
    last: int,
    points: np.ndarray,
    point_valid: np.ndarray,
    margin: float,
    start: np.ndarray,
    end: np.ndarray,
    start_normal: np.ndarray,
    end_normal: np.ndarray,
    edge_valid: np.ndarray,
    out_sum: np.ndarray,
    out_valid: np.ndarray,
    out_gradient: np.ndarray,
) -> None:  # pragma: no cover - numba
    """``sum_t max(phi + margin, 0)`` per ``(scene, group)`` and its gradient per point.

    ``points`` is ``(B, G, T, 2)``; each scene's ``G * T`` points are searched like
    :func:`_signed_distance_scenes` (groups are trajectories, so consecutive points are close).
    """
    G = point_valid.shape[1]
    T = point_valid.shape[2]
    index = np.zeros(G * T, np.int64)
    found = np.zeros(G * T, np.bool_)
    distance = np.zeros(G * T, np.float64)
    gradient = np.zeros((G * T, 2), np.float64)
    for b in range(first, last):
        _signed_distance_in_scene(
            points[b].reshape(G * T, 2),
            point_valid[b].reshape(G * T),
            start[b],
            end[b],
            start_normal[b],
            end_normal[b],
            edge_valid[b],
            index,
            found,
            distance,
            gradient,
        )
        for g in range(G):
            total = 0.0
            any_found = False
            for t in range(T):
                i = g * T + t
                hinge = distance[i] + margin
                active = found[i] and hinge > 0.0
                if active:
                    total += hinge
                any_found = any_found or found[i]
                out_gradient[b, g, t, 0] = gradient[i, 0] if active else 0.0
                out_gradient[b, g, t, 1] = gradient[i, 1] if active else 0.0
            out_sum[b, g] = total
            out_valid[b, g] = any_found


def numba_hinge_sums(
    points: Tensor,
    point_mask: Tensor,
    margin: float,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """``sum over T of max(phi + margin, 0)`` for ``(B, G, T, 2)`` points, on CPU.

    ``phi`` is the signed distance of
    :func:`~ontrack.geometry.signed_distance.signed_distance_to_edges`; masked points and
    scenes without edges add 0.

    Returns:
        ``sums`` ``(B, G)`` (dtype of ``points``), ``gradient`` ``(B, G, T, 2)`` of each sum
        w.r.t. the points and ``valid`` ``(B, G)`` (some point of the group has a distance).
    """
    B, G, T = point_mask.shape
    sums = torch.zeros(B, G, dtype=torch.float64)
    valid = torch.zeros(B, G, dtype=torch.bool)
    gradient = torch.zeros(B, G, T, 2, dtype=points.dtype)
    if B and G and T and start.shape[1]:
        _over_scenes(
            _hinge_sums_scenes,
            B,
            _numpy(points),
            _numpy(point_mask),
            float(margin),
            _numpy(start),
            _numpy(end),
            _numpy(start_normal),
            _numpy(end_normal),
            _numpy(edge_mask),
            sums.numpy(),
            valid.numpy(),
            gradient.numpy(),
        )
    return sums.to(points.dtype), gradient, valid


@numba.njit(cache=True, nogil=True)
def _direction_scenes(
    first: int,
    last: int,
    points: np.ndarray,
    point_heading: np.ndarray,
    point_valid: np.ndarray,
    point_defined: np.ndarray,
    elements: np.ndarray,
    element_valid: np.ndarray,
    element_heading: np.ndarray,
    dead_zone: float,
    margin: float,
    out_cost: np.ndarray,
    out_gradient: np.ndarray,
    out_found: np.ndarray,
    out_index: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Direction-consistency minimum, and its gradient, of every point of scenes first..last-1.

    The search is :func:`_nearest_points_in_scene`; the winner's cost is then recomputed in
    float64 with its gradient w.r.t. ``x, y`` and the point's heading (the derivative of
    ``|wrap(theta - gamma)|`` w.r.t. ``gamma`` is ``-sign(wrap(theta - gamma))``).
    """
    searched = np.zeros(point_valid.shape[1], np.float64)
    for b in range(first, last):
        _nearest_points_in_scene(
            points[b],
            point_valid[b],
            point_heading[b],
            point_defined[b],
            elements[b],
            element_valid[b],
            element_heading[b],
            dead_zone,
            margin,
            out_index[b],
            out_found[b],
            searched,
        )
        for i in range(point_valid.shape[1]):
            if not out_found[b, i] or searched[i] <= 0.0:
                continue  # a zero cost has a zero gradient
            e = out_index[b, i]
            x = np.float64(points[b, i, 0])
            y = np.float64(points[b, i, 1])
            wx = x - np.float64(elements[b, e, 0])
            wy = y - np.float64(elements[b, e, 1])
            distance = math.sqrt(wx * wx + wy * wy)
            cost = 0.0
            if distance > dead_zone:
                cost = distance - dead_zone
                out_gradient[b, i, 0] = wx / distance
                out_gradient[b, i, 1] = wy / distance
            if point_defined[b, i]:
                gap = _wrap(np.float64(element_heading[b, e]) - np.float64(point_heading[b, i]))
                if abs(gap) > margin:
                    cost += abs(gap) - margin
                    out_gradient[b, i, 2] = -1.0 if gap > 0.0 else 1.0
            out_cost[b, i] = cost


def numba_direction_costs(
    point_state: Tensor,
    point_mask: Tensor,
    point_defined: Tensor,
    elements: Tensor,
    element_mask: Tensor,
    element_heading: Tensor,
    dead_zone: float,
    margin: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Direction-consistency minimum per point with its gradient, on CPU.

    Same contract as :func:`ontrack.geometry._triton_kernels.triton_direction_costs` (whose
    segments are these element points): ``min over elements of max(d - dead_zone, 0) + defined
    * max(|wrap(theta - gamma)| - margin, 0)``.

    Args:
        point_state: ``(B, P, 3)`` ``x, y, heading`` of each point (radians).
        point_mask: ``(B, P)`` bool.
        point_defined: ``(B, P)`` bool, points that have a heading.
        elements: ``(B, E, 2)`` the centreline points.
        element_mask: ``(B, E)`` bool.
        element_heading: ``(B, E)`` radians.
        dead_zone: metres of free distance.
        margin: radians of free heading deviation.

    Returns:
        ``cost`` ``(B, P)`` (0 where not found), ``gradient`` ``(B, P, 3)`` w.r.t. ``x, y,
        heading`` (dtype of ``point_state``), ``found`` ``(B, P)`` and ``index`` ``(B, P)``.
    """
    B, P = point_mask.shape
    dtype = point_state.dtype
    # Each entry is written once, from float64: the same rounding as computing, then casting.
    cost = torch.zeros(B, P, dtype=dtype)
    gradient = torch.zeros(B, P, 3, dtype=dtype)
    found = torch.zeros(B, P, dtype=torch.bool)
    index = torch.zeros(B, P, dtype=torch.int64)
    if B and P and element_mask.shape[1]:
        state = point_state.detach()
        _over_scenes(
            _direction_scenes,
            B,
            _numpy(state[..., :2]),
            _numpy(state[..., 2]),
            _numpy(point_mask),
            _numpy(point_defined & point_mask),
            _numpy(elements),
            _numpy(element_mask),
            _numpy(element_heading.to(dtype)),
            float(dead_zone),
            float(margin),
            cost.numpy(),
            gradient.numpy(),
            found.numpy(),
            index.numpy(),
        )
    return cost, gradient, found, index


@numba.njit(cache=True, inline="always")
def _step(
    pred: np.ndarray,
    valid: np.ndarray,
    start: np.ndarray,
    has_start: bool,
    m: int,
    t: int,
) -> tuple[int, int, float, float, bool]:  # pragma: no cover - numba
    """The step whose direction is point ``t``'s heading: ``(to, from, dx, dy, both valid)``.

    ``from`` is -1 for the step from ``start``; see :func:`ontrack.losses.step_headings`.
    """
    T = valid.shape[1]
    if has_start:
        if t == 0:
            return (
                0,
                -1,
                np.float64(pred[m, 0, 0]) - np.float64(start[0]),
                np.float64(pred[m, 0, 1]) - np.float64(start[1]),
                bool(valid[m, 0]),
            )
        to = t
    else:
        if T < 2:
            return 0, 0, 0.0, 0.0, False
        to = max(t, 1)
    return (
        to,
        to - 1,
        np.float64(pred[m, to, 0]) - np.float64(pred[m, to - 1, 0]),
        np.float64(pred[m, to, 1]) - np.float64(pred[m, to - 1, 1]),
        bool(valid[m, to] and valid[m, to - 1] and valid[m, t]),
    )


@numba.njit(cache=True, nogil=True)
def _direction_sums_scenes(
    first: int,
    last: int,
    pred: np.ndarray,
    valid: np.ndarray,
    start: np.ndarray,
    has_start: bool,
    min_step: float,
    elements: np.ndarray,
    element_valid: np.ndarray,
    element_heading: np.ndarray,
    dead_zone: float,
    margin: float,
    out_sum: np.ndarray,
    out_valid: np.ndarray,
    out_gradient: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Direction-consistency loss per mode, and its gradient per point, of scenes first..last-1.

    Headings come from the steps (:func:`_step`), the minimum from
    :func:`_nearest_points_in_scene`,
    and the gradient of each point's cost goes to the point (distance part) and to both ends
    of its heading's step (``d atan2(dy, dx) = (-dy, dx) / |d|^2``). Sums and gradients are
    accumulated in float64 and written once per scene in the outputs' dtype (that of ``pred``):
    the same rounding as casting float64 results afterwards.
    """
    M = valid.shape[1]
    T = valid.shape[2]
    P = M * T
    heading = np.zeros(P, np.float64)
    defined = np.zeros(P, np.bool_)
    index = np.zeros(P, np.int64)
    found = np.zeros(P, np.bool_)
    searched = np.zeros(P, np.float64)
    points = np.empty((P, 2), np.float64)
    flat_valid = np.empty(P, np.bool_)
    gradient = np.zeros((M, T, 2), np.float64)
    limit = min_step * min_step
    for b in range(first, last):
        scene = pred[b]
        scene_valid = valid[b]
        origin = start[b]
        for m in range(M):
            for t in range(T):
                i = m * T + t
                points[i, 0] = pred[b, m, t, 0]
                points[i, 1] = pred[b, m, t, 1]
                flat_valid[i] = valid[b, m, t]
                _, _, dx, dy, both = _step(scene, scene_valid, origin, has_start, m, t)
                defined[i] = both and dx * dx + dy * dy >= limit
                heading[i] = math.atan2(dy, dx) if defined[i] else 0.0
        found[:] = False
        gradient[:] = 0.0
        _nearest_points_in_scene(
            points,
            flat_valid,
            heading,
            defined,
            elements[b],
            element_valid[b],
            element_heading[b],
            dead_zone,
            margin,
            index,
            found,
            searched,
        )
        for m in range(M):
            total = 0.0
            any_found = False
            for t in range(T):
                i = m * T + t
                if not found[i]:
                    continue
                any_found = True
                if searched[i] <= 0.0:
                    continue  # a zero cost has a zero gradient
                e = index[i]
                wx = points[i, 0] - np.float64(elements[b, e, 0])
                wy = points[i, 1] - np.float64(elements[b, e, 1])
                distance = math.sqrt(wx * wx + wy * wy)
                if distance > dead_zone:
                    total += distance - dead_zone
                    gradient[m, t, 0] += wx / distance
                    gradient[m, t, 1] += wy / distance
                if defined[i]:
                    gap = _wrap(np.float64(element_heading[b, e]) - heading[i])
                    if abs(gap) > margin:
                        total += abs(gap) - margin
                        to, frm, dx, dy, _ = _step(scene, scene_valid, origin, has_start, m, t)
                        # d cost / d heading = -sign(gap); d heading / d (to - from) below
                        scale = (-1.0 if gap > 0.0 else 1.0) / (dx * dx + dy * dy)
                        gradient[m, to, 0] += -dy * scale
                        gradient[m, to, 1] += dx * scale
                        if frm >= 0:
                            gradient[m, frm, 0] -= -dy * scale
                            gradient[m, frm, 1] -= dx * scale
            out_sum[b, m] = total
            out_valid[b, m] = any_found
        for m in range(M):
            for t in range(T):
                out_gradient[b, m, t, 0] = gradient[m, t, 0]
                out_gradient[b, m, t, 1] = gradient[m, t, 1]


def numba_direction_sums(
    pred: Tensor,
    valid: Tensor,
    start: Tensor | None,
    min_step: float,
    elements: Tensor,
    element_mask: Tensor,
    element_heading: Tensor,
    dead_zone: float,
    margin: float,
) -> tuple[Tensor, Tensor, Tensor]:
    """Direction-consistency loss per mode with its gradient w.r.t. the points, on CPU.

    ``sum_t min_c max(|p_t - c| - dead_zone, 0) + defined_t * max(|wrap(theta_c - gamma_t)| -
    margin, 0)``, with the headings ``gamma_t`` of :func:`ontrack.losses.step_headings` (the
    step into each point; from ``start`` for the first, else the second step's; no heading for
    a step shorter than ``min_step`` or with an invalid end). ``start`` gets no gradient.

    Args:
        pred: ``(B, M, T, 2)`` CPU tensor, float32 or float64.
        valid: ``(B, M, T)`` bool.
        start: ``(B, 2)`` or None.
        min_step: shortest step, metres, that defines a heading.
        elements: ``(B, E, 2)`` centreline points.
        element_mask: ``(B, E)`` their validity.
        element_heading: ``(B, E)`` their headings, radians.
        dead_zone: metres of free distance.
        margin: radians of free heading deviation.

    Returns:
        ``sums`` ``(B, M)`` (dtype of ``pred``), ``gradient`` ``(B, M, T, 2)`` of each sum
        w.r.t. the points, and ``valid`` ``(B, M)`` (some point of the mode found a centreline).
    """
    B, M, T = valid.shape
    # Written by the kernel from float64 (every entry of a scene with elements).
    sums = torch.zeros(B, M, dtype=pred.dtype)
    found = torch.zeros(B, M, dtype=torch.bool)
    gradient = torch.zeros(B, M, T, 2, dtype=pred.dtype)
    if B and M and T and elements.shape[1]:
        origin = start if start is not None else pred.new_zeros(B, 2)
        _over_scenes(
            _direction_sums_scenes,
            B,
            _numpy(pred),
            _numpy(valid),
            _numpy(origin.to(pred.dtype)),
            start is not None,
            float(min_step),
            _numpy(elements),
            _numpy(element_mask),
            _numpy(element_heading.to(pred.dtype)),
            float(dead_zone),
            float(margin),
            sums.numpy(),
            found.numpy(),
            gradient.numpy(),
        )
    return sums, gradient, found
