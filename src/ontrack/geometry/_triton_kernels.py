"""GPU backend of the nearest-element search, the signed distance and the fused loss terms (Triton).

Same contracts as the numba CPU kernels (:mod:`ontrack.geometry._numba_kernels`): the index of
the minimising segment per point for the two built-in cost models, the signed distance to
oriented edges with its gradient, the offroad hinge summed over time with its gradient, and the
direction-consistency minimum (distance + heading hinge) with its gradient.

Design: brute force, tiled. One program takes a block of ``BLOCK_P`` consecutive points of one
scene and walks over that scene's segments in tiles of ``BLOCK_E``, keeping the running minimum
cost and its index in registers (no pair is ever written to memory; ties go to the lowest
index). The winner is then evaluated once more in float64 (value and gradient), so that float32
inputs give the float64-rounded answer of the numba kernels whenever the two searches agree on
the winner (they can only disagree on exact or near-exact ties, where the values agree anyway).
At the sizes of the losses (a 200 m box holds ~250 edges, a batch holds ``B * M * T`` points) a
scene's edges fit in a few tiles, so an index with culling (the CPU kernels' design) would
replace a few thousand fused multiply-adds per point by divergent tree walks; the tiled kernel
is the first design and ``python -m ontrack.bench losses --device cuda`` measures it against the
torch backend (which culls) and the all-pairs formulation.

Nothing here synchronises with the host: launches depend only on shapes, and empty inputs are
decided from shapes too.

Without a GPU the kernels run in Triton's interpreter on CPU tensors: set ``TRITON_INTERPRET=1``
before the first import of this module (it decides how the kernels are compiled) and force the
backend with ``ONTRACK_SEARCH_BACKEND=triton``.
"""

from __future__ import annotations

import math
import os

import torch
import triton
import triton.language as tl
from torch import Tensor

#: Points per program and segments per tile of the search loop on a GPU.
BLOCK_POINTS = 64
BLOCK_EDGES = 64
#: The same in the interpreter, where every tile is a handful of numpy calls: few points per
#: program, wide tiles (the kernels are the same code; only these constants differ).
INTERPRETED_BLOCK_POINTS = 16
INTERPRETED_BLOCK_EDGES = 4096
#: Longest trajectory that the fused hinge kernel takes in one program; longer ones are summed
#: from the per-point kernel.
MAX_FUSED_STEPS = 1024

#: Globals read inside a kernel must be compile-time constants.
_PI = tl.constexpr(math.pi)


@triton.jit
def _wrap_near(angle):  # type: ignore[no-untyped-def]
    """Wrap an angle in ``[-3 pi, 3 pi]`` to ``[-pi, pi]`` (differences of wrapped angles)."""
    angle = tl.where(angle > _PI, angle - 2.0 * _PI, angle)
    return tl.where(angle < -_PI, angle + 2.0 * _PI, angle)


@triton.jit
def _search(  # type: ignore[no-untyped-def]
    x,
    y,
    heading,
    defined,
    scene,
    E,
    start_ptr,
    end_ptr,
    seg_mask_ptr,
    seg_heading_ptr,
    dead_zone,
    margin,
    HEADING: tl.constexpr,
    BLOCK_P: tl.constexpr,
    BLOCK_E: tl.constexpr,
):
    """Running minimum over the scene's segments: ``(best cost, best index)`` per point.

    The cost is the squared distance, or with ``HEADING`` the heading model's cost
    ``max(d - dead_zone, 0) + defined * max(|wrap(seg_heading - heading)| - margin, 0)``.
    """
    best = tl.full((BLOCK_P,), float("inf"), x.dtype)
    best_index = tl.zeros((BLOCK_P,), tl.int32)
    base = scene * E
    for e0 in range(0, E, BLOCK_E):
        offsets = e0 + tl.arange(0, BLOCK_E)
        inside = offsets < E
        row = base + offsets
        ax = tl.load(start_ptr + row * 2, mask=inside, other=0.0)
        ay = tl.load(start_ptr + row * 2 + 1, mask=inside, other=0.0)
        dx = tl.load(end_ptr + row * 2, mask=inside, other=0.0) - ax
        dy = tl.load(end_ptr + row * 2 + 1, mask=inside, other=0.0) - ay
        usable = tl.load(seg_mask_ptr + row, mask=inside, other=0) != 0
        length_sq = dx * dx + dy * dy
        inverse = tl.where(length_sq > 0.0, 1.0 / tl.where(length_sq > 0.0, length_sq, 1.0), 0.0)
        wx = x[:, None] - ax[None, :]
        wy = y[:, None] - ay[None, :]
        t = (wx * dx[None, :] + wy * dy[None, :]) * inverse[None, :]
        t = tl.minimum(tl.maximum(t, 0.0), 1.0)
        cx = wx - t * dx[None, :]
        cy = wy - t * dy[None, :]
        cost = cx * cx + cy * cy
        if HEADING:
            seg_heading = tl.load(seg_heading_ptr + row, mask=inside, other=0.0)
            gap = tl.abs(_wrap_near(seg_heading[None, :] - heading[:, None]))
            yaw = tl.where(defined[:, None], tl.maximum(gap - margin, 0.0), 0.0)
            cost = tl.maximum(tl.sqrt(cost) - dead_zone, 0.0) + yaw
        cost = tl.where(usable[None, :], cost, float("inf"))
        tile_best = tl.min(cost, axis=1)
        tile_index = tl.argmin(cost, axis=1)
        better = tile_best < best
        best = tl.where(better, tile_best, best)
        best_index = tl.where(better, e0 + tile_index, best_index)
    return best, best_index


@triton.jit
def _edge_distance(  # type: ignore[no-untyped-def]
    x,
    y,
    row,
    found,
    start_ptr,
    end_ptr,
    start_normal_ptr,
    end_normal_ptr,
):
    """Signed distance to edge ``row`` (flat index) and its gradient, in float64.

    The contract of ``signed_distance_to_edges``: interior -> side of the edge's line (right of it
    positive), gradient its outward normal; vertex -> sign of ``(p - v) . n_v``, gradient
    ``sign * (p - v) / |p - v|`` (0 exactly on the vertex). Zeros where not ``found``.
    """
    x = x.to(tl.float64)
    y = y.to(tl.float64)
    ax = tl.load(start_ptr + row * 2, mask=found, other=0.0).to(tl.float64)
    ay = tl.load(start_ptr + row * 2 + 1, mask=found, other=0.0).to(tl.float64)
    bx = tl.load(end_ptr + row * 2, mask=found, other=0.0).to(tl.float64)
    by = tl.load(end_ptr + row * 2 + 1, mask=found, other=0.0).to(tl.float64)
    dx = bx - ax
    dy = by - ay
    wx = x - ax
    wy = y - ay
    length_sq = dx * dx + dy * dy
    positive = length_sq > 0.0
    t = tl.where(positive, (wx * dx + wy * dy) / tl.where(positive, length_sq, 1.0), 0.0)
    t = tl.minimum(tl.maximum(t, 0.0), 1.0)
    interior = (t > 0.0) & (t < 1.0)
    length = tl.sqrt(tl.where(positive, length_sq, 1.0))
    ux = dx / length
    uy = dy / length
    at_start = t <= 0.0
    vx = tl.where(at_start, wx, x - bx)
    vy = tl.where(at_start, wy, y - by)
    snx = tl.load(start_normal_ptr + row * 2, mask=found, other=0.0).to(tl.float64)
    sny = tl.load(start_normal_ptr + row * 2 + 1, mask=found, other=0.0).to(tl.float64)
    enx = tl.load(end_normal_ptr + row * 2, mask=found, other=0.0).to(tl.float64)
    eny = tl.load(end_normal_ptr + row * 2 + 1, mask=found, other=0.0).to(tl.float64)
    nx = tl.where(at_start, snx, enx)
    ny = tl.where(at_start, sny, eny)
    sign = tl.where(vx * nx + vy * ny < 0.0, -1.0, 1.0).to(tl.float64)
    norm = tl.sqrt(vx * vx + vy * vy)
    safe = tl.where(norm > 0.0, norm, 1.0)
    distance = tl.where(interior, uy * wx - ux * wy, sign * norm)
    gx = tl.where(interior, uy, tl.where(norm > 0.0, sign * vx / safe, 0.0))
    gy = tl.where(interior, -ux, tl.where(norm > 0.0, sign * vy / safe, 0.0))
    distance = tl.where(found, distance, 0.0)
    gx = tl.where(found, gx, 0.0)
    gy = tl.where(found, gy, 0.0)
    return distance, gx, gy


@triton.jit
def _nearest_kernel(  # type: ignore[no-untyped-def]
    points_ptr,
    point_mask_ptr,
    heading_ptr,
    defined_ptr,
    start_ptr,
    end_ptr,
    seg_mask_ptr,
    seg_heading_ptr,
    index_ptr,
    found_ptr,
    P,
    E,
    dead_zone,
    margin,
    HEADING: tl.constexpr,
    BLOCK_P: tl.constexpr,
    BLOCK_E: tl.constexpr,
):
    scene = tl.program_id(1).to(tl.int64)
    offsets = tl.program_id(0) * BLOCK_P + tl.arange(0, BLOCK_P)
    inside = offsets < P
    row = scene * P + offsets
    x = tl.load(points_ptr + row * 2, mask=inside, other=0.0)
    y = tl.load(points_ptr + row * 2 + 1, mask=inside, other=0.0)
    valid = (tl.load(point_mask_ptr + row, mask=inside, other=0) != 0) & inside
    if HEADING:
        heading = tl.load(heading_ptr + row, mask=inside, other=0.0)
        defined = (tl.load(defined_ptr + row, mask=inside, other=0) != 0) & valid
    else:
        heading = x
        defined = valid
    best, best_index = _search(
        x, y, heading, defined, scene, E, start_ptr, end_ptr, seg_mask_ptr, seg_heading_ptr,
        dead_zone, margin, HEADING, BLOCK_P, BLOCK_E,
    )  # fmt: skip
    found = valid & (best < float("inf"))
    tl.store(index_ptr + row, tl.where(found, best_index, 0).to(tl.int64), mask=inside)
    tl.store(found_ptr + row, found, mask=inside)


@triton.jit
def _signed_distance_kernel(  # type: ignore[no-untyped-def]
    points_ptr,
    point_mask_ptr,
    start_ptr,
    end_ptr,
    start_normal_ptr,
    end_normal_ptr,
    edge_mask_ptr,
    distance_ptr,
    gradient_ptr,
    found_ptr,
    index_ptr,
    P,
    E,
    BLOCK_P: tl.constexpr,
    BLOCK_E: tl.constexpr,
):
    scene = tl.program_id(1).to(tl.int64)
    offsets = tl.program_id(0) * BLOCK_P + tl.arange(0, BLOCK_P)
    inside = offsets < P
    row = scene * P + offsets
    x = tl.load(points_ptr + row * 2, mask=inside, other=0.0)
    y = tl.load(points_ptr + row * 2 + 1, mask=inside, other=0.0)
    valid = (tl.load(point_mask_ptr + row, mask=inside, other=0) != 0) & inside
    best, best_index = _search(
        x, y, x, valid, scene, E, start_ptr, end_ptr, edge_mask_ptr, start_ptr,
        0.0, 0.0, False, BLOCK_P, BLOCK_E,
    )  # fmt: skip
    found = valid & (best < float("inf"))
    edge = scene * E + best_index
    distance, gx, gy = _edge_distance(
        x, y, edge, found, start_ptr, end_ptr, start_normal_ptr, end_normal_ptr
    )
    out = distance_ptr.dtype.element_ty
    tl.store(distance_ptr + row, distance.to(out), mask=inside)
    tl.store(gradient_ptr + row * 2, gx.to(out), mask=inside)
    tl.store(gradient_ptr + row * 2 + 1, gy.to(out), mask=inside)
    tl.store(found_ptr + row, found, mask=inside)
    tl.store(index_ptr + row, tl.where(found, best_index, 0).to(tl.int64), mask=inside)


@triton.jit
def _hinge_sums_kernel(  # type: ignore[no-untyped-def]
    points_ptr,
    point_mask_ptr,
    start_ptr,
    end_ptr,
    start_normal_ptr,
    end_normal_ptr,
    edge_mask_ptr,
    sums_ptr,
    valid_ptr,
    gradient_ptr,
    G,
    T,
    E,
    margin,
    BLOCK_T: tl.constexpr,
    BLOCK_E: tl.constexpr,
):
    """One program per trajectory ``(scene, group)``: ``sum_t max(phi + margin, 0)``."""
    group = tl.program_id(0).to(tl.int64)
    scene = group // G
    steps = tl.arange(0, BLOCK_T)
    inside = steps < T
    row = group * T + steps
    x = tl.load(points_ptr + row * 2, mask=inside, other=0.0)
    y = tl.load(points_ptr + row * 2 + 1, mask=inside, other=0.0)
    valid = (tl.load(point_mask_ptr + row, mask=inside, other=0) != 0) & inside
    best, best_index = _search(
        x, y, x, valid, scene, E, start_ptr, end_ptr, edge_mask_ptr, start_ptr,
        0.0, 0.0, False, BLOCK_T, BLOCK_E,
    )  # fmt: skip
    found = valid & (best < float("inf"))
    edge = scene * E + best_index
    distance, gx, gy = _edge_distance(
        x, y, edge, found, start_ptr, end_ptr, start_normal_ptr, end_normal_ptr
    )
    hinge = distance + margin
    active = found & (hinge > 0.0)
    total = tl.sum(tl.where(active, hinge, 0.0), axis=0)
    out = gradient_ptr.dtype.element_ty
    tl.store(gradient_ptr + row * 2, tl.where(active, gx, 0.0).to(out), mask=inside)
    tl.store(gradient_ptr + row * 2 + 1, tl.where(active, gy, 0.0).to(out), mask=inside)
    tl.store(sums_ptr + group, total.to(out))
    tl.store(valid_ptr + group, tl.max(found.to(tl.int32), axis=0) > 0)


@triton.jit
def _direction_kernel(  # type: ignore[no-untyped-def]
    points_ptr,
    heading_ptr,
    point_mask_ptr,
    defined_ptr,
    start_ptr,
    end_ptr,
    seg_mask_ptr,
    seg_heading_ptr,
    cost_ptr,
    gradient_ptr,
    found_ptr,
    index_ptr,
    P,
    E,
    dead_zone,
    margin,
    BLOCK_P: tl.constexpr,
    BLOCK_E: tl.constexpr,
):
    """Direction-consistency minimum per point and its gradient w.r.t. ``(x, y, heading)``."""
    scene = tl.program_id(1).to(tl.int64)
    offsets = tl.program_id(0) * BLOCK_P + tl.arange(0, BLOCK_P)
    inside = offsets < P
    row = scene * P + offsets
    x = tl.load(points_ptr + row * 2, mask=inside, other=0.0)
    y = tl.load(points_ptr + row * 2 + 1, mask=inside, other=0.0)
    heading = tl.load(heading_ptr + row, mask=inside, other=0.0)
    valid = (tl.load(point_mask_ptr + row, mask=inside, other=0) != 0) & inside
    defined = (tl.load(defined_ptr + row, mask=inside, other=0) != 0) & valid
    best, best_index = _search(
        x, y, heading, defined, scene, E, start_ptr, end_ptr, seg_mask_ptr, seg_heading_ptr,
        dead_zone, margin, True, BLOCK_P, BLOCK_E,
    )  # fmt: skip
    found = valid & (best < float("inf"))
    seg = scene * E + best_index
    # The winner's cost again in float64, with its gradient.
    x64 = x.to(tl.float64)
    y64 = y.to(tl.float64)
    ax = tl.load(start_ptr + seg * 2, mask=found, other=0.0).to(tl.float64)
    ay = tl.load(start_ptr + seg * 2 + 1, mask=found, other=0.0).to(tl.float64)
    dx = tl.load(end_ptr + seg * 2, mask=found, other=0.0).to(tl.float64) - ax
    dy = tl.load(end_ptr + seg * 2 + 1, mask=found, other=0.0).to(tl.float64) - ay
    wx = x64 - ax
    wy = y64 - ay
    length_sq = dx * dx + dy * dy
    positive = length_sq > 0.0
    t = tl.where(positive, (wx * dx + wy * dy) / tl.where(positive, length_sq, 1.0), 0.0)
    t = tl.minimum(tl.maximum(t, 0.0), 1.0)
    cx = wx - t * dx
    cy = wy - t * dy
    distance = tl.sqrt(cx * cx + cy * cy)
    far = distance > dead_zone
    safe = tl.where(distance > 0.0, distance, 1.0)
    position = tl.maximum(distance - dead_zone, 0.0)
    gx = tl.where(far & (distance > 0.0), cx / safe, 0.0)
    gy = tl.where(far & (distance > 0.0), cy / safe, 0.0)
    seg_heading = tl.load(seg_heading_ptr + seg, mask=found, other=0.0).to(tl.float64)
    gap = _wrap_near(seg_heading - heading.to(tl.float64))
    error = tl.abs(gap)
    turning = defined & (error > margin)
    yaw = tl.where(turning, error - margin, 0.0)
    sign = tl.where(gap > 0.0, 1.0, tl.where(gap < 0.0, -1.0, 0.0)).to(tl.float64)
    gh = tl.where(turning, -sign, 0.0)
    out = cost_ptr.dtype.element_ty
    tl.store(cost_ptr + row, tl.where(found, position + yaw, 0.0).to(out), mask=inside)
    tl.store(gradient_ptr + row * 3, tl.where(found, gx, 0.0).to(out), mask=inside)
    tl.store(gradient_ptr + row * 3 + 1, tl.where(found, gy, 0.0).to(out), mask=inside)
    tl.store(gradient_ptr + row * 3 + 2, tl.where(found, gh, 0.0).to(out), mask=inside)
    tl.store(found_ptr + row, found, mask=inside)
    tl.store(index_ptr + row, tl.where(found, best_index, 0).to(tl.int64), mask=inside)


def _flat(tensor: Tensor, dtype: torch.dtype | None = None) -> Tensor:
    """Detached contiguous copy-free view (cast to ``dtype`` when given)."""
    tensor = tensor.detach()
    if dtype is not None:
        tensor = tensor.to(dtype)
    return tensor.contiguous()


def _blocks() -> tuple[int, int]:
    """``(points per program, segments per tile)`` for the current mode."""
    if os.environ.get("TRITON_INTERPRET", "") not in ("", "0"):
        return INTERPRETED_BLOCK_POINTS, INTERPRETED_BLOCK_EDGES
    return BLOCK_POINTS, BLOCK_EDGES


def _grid(points: int, scenes: int) -> tuple[int, int]:
    return (triton.cdiv(points, _blocks()[0]), scenes)


def triton_nearest_elements(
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
    """Index of the minimising segment per point; same contract as ``numba_nearest_elements``.

    Args:
        points: ``(B, P, 2)`` float32 or float64 (CUDA, or CPU in the interpreter).
        point_mask: ``(B, P)`` bool.
        seg_start: ``(B, E, 2)``, same dtype as ``points``.
        seg_end: ``(B, E, 2)``.
        seg_mask: ``(B, E)`` bool.
        dead_zone: distance free of cost (heading cost model only).
        point_heading: ``(B, P)`` radians; given with ``point_defined`` and ``segment_heading``
            it selects the heading cost model.
        point_defined: ``(B, P)`` bool.
        segment_heading: ``(B, E)`` radians.
        margin: free heading deviation, radians.

    Returns:
        ``index`` ``(B, P)`` int64 into ``E`` (0 where not found) and ``found`` ``(B, P)`` bool.
    """
    B, P = point_mask.shape
    E = seg_mask.shape[1]
    device = points.device
    index = torch.zeros(B, P, dtype=torch.int64, device=device)
    found = torch.zeros(B, P, dtype=torch.bool, device=device)
    if B == 0 or P == 0 or E == 0:
        return index, found
    heading_model = point_heading is not None
    if point_heading is not None:
        if point_defined is None or segment_heading is None:
            raise ValueError("point_heading needs point_defined and segment_heading")
        headings = _flat(point_heading, points.dtype)
        defined = _flat(point_defined & point_mask)
        seg_heading = _flat(segment_heading, points.dtype)
    else:
        headings = points.new_zeros(1)
        defined = point_mask.new_zeros(1)
        seg_heading = points.new_zeros(1)
    _nearest_kernel[_grid(P, B)](
        _flat(points),
        _flat(point_mask),
        headings,
        defined,
        _flat(seg_start),
        _flat(seg_end),
        _flat(seg_mask),
        seg_heading,
        index,
        found,
        P,
        E,
        float(dead_zone),
        float(margin),
        HEADING=heading_model,
        BLOCK_P=_blocks()[0],
        BLOCK_E=_blocks()[1],
    )
    return index, found


def triton_signed_distance(
    points: Tensor,
    point_mask: Tensor,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Signed distance to oriented edges with its gradient; see ``numba_signed_distance``.

    Returns:
        ``distance`` ``(B, P)`` (dtype of ``points``), ``gradient`` ``(B, P, 2)``, ``valid``
        ``(B, P)`` and ``edge`` ``(B, P)``.
    """
    B, P = point_mask.shape
    E = edge_mask.shape[1]
    device = points.device
    distance = torch.zeros(B, P, dtype=points.dtype, device=device)
    gradient = torch.zeros(B, P, 2, dtype=points.dtype, device=device)
    found = torch.zeros(B, P, dtype=torch.bool, device=device)
    index = torch.zeros(B, P, dtype=torch.int64, device=device)
    if B and P and E:
        _signed_distance_kernel[_grid(P, B)](
            _flat(points),
            _flat(point_mask),
            _flat(start),
            _flat(end),
            _flat(start_normal),
            _flat(end_normal),
            _flat(edge_mask),
            distance,
            gradient,
            found,
            index,
            P,
            E,
            BLOCK_P=_blocks()[0],
            BLOCK_E=_blocks()[1],
        )
    return distance, gradient, found, index


def triton_hinge_sums(
    points: Tensor,
    point_mask: Tensor,
    margin: float,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """``sum over T of max(phi + margin, 0)`` for ``(B, G, T, 2)`` points (``numba_hinge_sums``).

    Returns:
        ``sums`` ``(B, G)``, ``gradient`` ``(B, G, T, 2)`` of each sum w.r.t. the points and
        ``valid`` ``(B, G)``.
    """
    B, G, T = point_mask.shape
    E = edge_mask.shape[1]
    device = points.device
    if T > MAX_FUSED_STEPS:
        distance, gradient, found, _ = triton_signed_distance(
            points.reshape(B, G * T, 2),
            point_mask.reshape(B, G * T),
            start,
            end,
            start_normal,
            end_normal,
            edge_mask,
        )
        hinge = (distance + margin).reshape(B, G, T)
        active = found.reshape(B, G, T) & (hinge > 0)
        sums = torch.where(active, hinge, 0.0).sum(-1)
        gradient = torch.where(active.unsqueeze(-1), gradient.reshape(B, G, T, 2), 0.0)
        return sums, gradient, found.reshape(B, G, T).any(-1)
    sums = torch.zeros(B, G, dtype=points.dtype, device=device)
    valid = torch.zeros(B, G, dtype=torch.bool, device=device)
    gradient = torch.zeros(B, G, T, 2, dtype=points.dtype, device=device)
    if B and G and T and E:
        _hinge_sums_kernel[(B * G,)](
            _flat(points),
            _flat(point_mask),
            _flat(start),
            _flat(end),
            _flat(start_normal),
            _flat(end_normal),
            _flat(edge_mask),
            sums,
            valid,
            gradient,
            G,
            T,
            E,
            float(margin),
            BLOCK_T=max(triton.next_power_of_2(T), 16),
            BLOCK_E=_blocks()[1],
        )
    return sums, gradient, valid


def triton_direction_costs(
    point_state: Tensor,
    point_mask: Tensor,
    point_defined: Tensor,
    seg_start: Tensor,
    seg_end: Tensor,
    seg_mask: Tensor,
    segment_heading: Tensor,
    dead_zone: float,
    margin: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Direction-consistency minimum per point with its gradient.

    ``min over segments of max(d - dead_zone, 0) + defined * max(|wrap(theta - gamma)| -
    margin, 0)``, the cost model of :class:`~ontrack.geometry.HeadingTerm`.

    Args:
        point_state: ``(B, P, 3)`` ``x, y, heading`` of each point (radians in (-pi, pi]).
        point_mask: ``(B, P)`` bool.
        point_defined: ``(B, P)`` bool, points that have a heading.
        seg_start: ``(B, E, 2)`` (the centreline points: ``seg_end`` is the same tensor).
        seg_end: ``(B, E, 2)``.
        seg_mask: ``(B, E)`` bool.
        segment_heading: ``(B, E)`` radians.
        dead_zone: metres of free distance.
        margin: radians of free heading deviation.

    Returns:
        ``cost`` ``(B, P)`` (0 where not found), ``gradient`` ``(B, P, 3)`` w.r.t. ``x, y,
        heading``, ``found`` ``(B, P)`` and ``index`` ``(B, P)``.
    """
    B, P = point_mask.shape
    E = seg_mask.shape[1]
    device = point_state.device
    dtype = point_state.dtype
    cost = torch.zeros(B, P, dtype=dtype, device=device)
    gradient = torch.zeros(B, P, 3, dtype=dtype, device=device)
    found = torch.zeros(B, P, dtype=torch.bool, device=device)
    index = torch.zeros(B, P, dtype=torch.int64, device=device)
    if B and P and E:
        state = point_state.detach()
        _direction_kernel[_grid(P, B)](
            _flat(state[..., :2]),
            _flat(state[..., 2]),
            _flat(point_mask),
            _flat(point_defined),
            _flat(seg_start),
            _flat(seg_end),
            _flat(seg_mask),
            _flat(segment_heading, dtype),
            cost,
            gradient,
            found,
            index,
            P,
            E,
            float(dead_zone),
            float(margin),
            BLOCK_P=_blocks()[0],
            BLOCK_E=_blocks()[1],
        )
    return cost, gradient, found, index
