"""The ``"torch"`` backend of the nearest-element search: hierarchical ball culling.

This backend runs on any device and takes any cost model (:mod:`ontrack.geometry.cost_models`).
It never materialises all point-segment pairs of a batch:

1. Points of each scene are ordered along a Morton (Z-order) curve and cut into groups of
   ``group_size`` spatial neighbours, each bounded by a ball (centre ``c``, radius ``r``).
2. For every group the distance from ``c`` to every segment of its scene is computed
   (``points / group_size x segments`` pairs) and only segments that can still be the minimiser
   for some point of the group are kept: with ``d*`` the smallest centre distance, a segment at
   centre distance ``d`` is kept iff ``d <= max(d* + r, dead_zone) + r + slack`` (triangle
   inequality; see :func:`~ontrack.geometry.nearest_elements` for the cost model this bound
   assumes).
3. The exact cost is evaluated only between each point and its group's candidates, in chunks of
   at most ``budget`` pairs.

With the built-in :class:`~ontrack.geometry.HeadingTerm` the bounds of the heading part per
group come from the arc that encloses the group's headings: a segment is kept for a group iff
its lower bound over the group does not exceed the smallest upper bound of any segment.

Culling is hierarchical: the points of a whole scene first, then groups of ``group_sizes[0]``
Morton-ordered points, then groups of ``group_sizes[1]`` inside those, and so on; each level
only looks at the candidates its parent kept.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from ontrack.geometry.cost_models import HeadingTerm, PairCost
from ontrack.geometry.frames import wrap_angle
from ontrack.geometry.segments import segment_terms, squared_distance_xy

__all__ = ["culled_nearest_elements", "morton_order", "use_compiled_kernels"]

_MORTON_BITS = 10


def _spread_bits(values: Tensor) -> Tensor:
    """Insert a zero bit between the low 16 bits of ``values`` (int64)."""
    v = values & 0xFFFF
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    v = (v | (v << 1)) & 0x55555555
    return v


def morton_order(points: Tensor, mask: Tensor) -> Tensor:
    """Per-scene permutation that sorts valid points along a Z-order curve, invalid ones last.

    Args:
        points: ``(B, P, 2)``.
        mask: ``(B, P)`` validity.

    Returns:
        ``(B, P)`` int64 permutation (indices into ``P``).
    """
    big = torch.finfo(points.dtype).max
    low = torch.where(mask.unsqueeze(-1), points, big).amin(1, keepdim=True)
    high = torch.where(mask.unsqueeze(-1), points, -big).amax(1, keepdim=True)
    low = torch.where(torch.isfinite(low) & (low < big), low, 0.0)
    span = (high - low).clamp_min(1e-9)
    cells = (1 << _MORTON_BITS) - 1
    quantised = ((points - low) / span * cells).clamp(0, cells).to(torch.int64)
    key = _spread_bits(quantised[..., 0]) | (_spread_bits(quantised[..., 1]) << 1)
    key = torch.where(mask, key, 1 << (2 * _MORTON_BITS + 1))
    return torch.argsort(key, dim=1, stable=True)


def culled_nearest_elements(
    points: Tensor,
    point_mask: Tensor,
    seg_start: Tensor,
    seg_end: Tensor,
    seg_mask: Tensor,
    *,
    dead_zone: float,
    slack: float,
    pair_cost: PairCost | None,
    heading: HeadingTerm | None,
    group_sizes: tuple[int, ...],
    budget: int,
) -> tuple[Tensor, Tensor]:
    """:func:`~ontrack.geometry.nearest_elements` with tensor operations (module docstring).

    The arguments are those of :func:`~ontrack.geometry.nearest_elements`, already checked
    (``group_sizes`` decreasing divisors, ``pair_cost`` and ``heading`` exclusive). Runs without
    autograd.

    Returns:
        ``index`` ``(B, P)`` int64 into ``E`` (0 where not found) and ``found`` ``(B, P)``.
    """
    with torch.no_grad():
        search = _Search(
            points.detach(),
            point_mask,
            seg_start.detach(),
            seg_end.detach(),
            seg_mask,
            dead_zone,
            slack,
            pair_cost,
            heading,
            group_sizes,
            budget,
        )
        return search.run()


#: Columns of a level's bound table, one row per group: ball centre and radius, the arc that
#: encloses the group's headings, and flags (1.0 / 0.0).
_LEVEL_COLUMNS = (
    "centre_x",
    "centre_y",
    "radius",
    "arc_centre",
    "arc_half_width",
    "any_heading_defined",
    "any_heading_undefined",
    "occupied",
)


def _bound_kernel(
    bounds: Tensor, seg: Tensor, dead_zone: float, slack: float, margin: float, heading: bool
) -> tuple[Tensor, Tensor]:
    """Lower and upper bound of the cost of each (group, segment) pair over the group's points.

    ``bounds`` rows follow :data:`_LEVEL_COLUMNS`; ``seg`` rows are ``ax, ay, dx, dy, 1/|d|^2,
    heading``. The distance part is bounded with the group's ball, the heading part with the arc
    enclosing the group's headings (or by ``[0, slack]`` for a generic cost).
    """
    dist = squared_distance_xy(
        bounds[:, 0], bounds[:, 1], seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3], seg[:, 4]
    ).sqrt()
    radius = bounds[:, 2]
    lower = torch.relu(dist - radius - dead_zone)
    upper = torch.relu(dist + radius - dead_zone)
    if not heading:
        return lower, upper + slack
    gap = wrap_angle(seg[:, 5] - bounds[:, 3]).abs()
    width = bounds[:, 4]
    lower = lower + torch.where(bounds[:, 6] > 0, 0.0, torch.relu(gap - width - margin))
    upper = upper + torch.where(
        bounds[:, 5] > 0, torch.relu((gap + width).clamp_max(math.pi) - margin), 0.0
    )
    return lower, upper


def _cost_kernel(
    pts: Tensor, seg: Tensor, dead_zone: float, margin: float, heading: bool
) -> Tensor:
    """Exact cost of ``(N, g)`` point-segment pairs; ``inf`` for padding points.

    ``pts`` rows are ``x, y, heading, heading defined, valid``; ``seg`` is ``(N, 1, 6)``. Without a
    heading term the cost is the squared distance (same order as the distance).
    """
    dist_sq = squared_distance_xy(
        pts[..., 0], pts[..., 1], seg[..., 0], seg[..., 1], seg[..., 2], seg[..., 3], seg[..., 4]
    )
    if heading:
        yaw = torch.relu(wrap_angle(seg[..., 5] - pts[..., 2]).abs() - margin) * pts[..., 3]
        cost = torch.relu(dist_sq.sqrt() - dead_zone) + yaw
    else:
        cost = dist_sq
    return torch.where(pts[..., 4] > 0, cost, torch.inf)


_EAGER_KERNELS: dict[str, Callable[..., Any]] = {"bounds": _bound_kernel, "cost": _cost_kernel}
_KERNELS: dict[str, Callable[..., Any]] = dict(_EAGER_KERNELS)


def use_compiled_kernels(enabled: bool = True) -> None:
    """Fuse the search's elementwise kernels with ``torch.compile`` (off by default).

    The first search per process then compiles (tens of seconds on CPU, needs a C++ compiler);
    ``dynamic=True`` keeps varying batch sizes and candidate counts from recompiling. Setting the
    environment variable ``ONTRACK_COMPILE=1`` enables it at import. Results are identical up to
    floating-point rounding.
    """
    if enabled:
        for name, kernel in _EAGER_KERNELS.items():
            _KERNELS[name] = torch.compile(kernel, dynamic=True)
    else:
        _KERNELS.update(_EAGER_KERNELS)


if os.environ.get("ONTRACK_COMPILE", "") not in ("", "0"):
    use_compiled_kernels(True)


def _relative_to_scene_origin(
    points: Tensor, seg_start: Tensor, seg_end: Tensor, seg_mask: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Points and segments relative to the mean valid segment start of their scene.

    float32 keeps its precision in city coordinates only near the origin.
    """
    seg_count = seg_mask.sum(1, keepdim=True).clamp_min(1).unsqueeze(-1)
    origin = torch.where(seg_mask.unsqueeze(-1), seg_start, 0.0).sum(1, keepdim=True)
    origin = origin / seg_count
    return points - origin, seg_start - origin, seg_end - origin


def _segment_rows(
    seg_start: Tensor, seg_end: Tensor, heading: HeadingTerm | None, dtype: torch.dtype
) -> Tensor:
    """``(B * E, 6)`` rows ``ax, ay, dx, dy, 1/|d|^2, heading``: one gather fetches them all.

    The headings are taken in ``dtype``, the points' dtype.
    """
    seg_heading = (
        heading.segment_heading.to(dtype)
        if heading is not None
        else torch.zeros_like(seg_start[..., 0])
    )
    return torch.stack([*segment_terms(seg_start, seg_end), seg_heading], -1).reshape(-1, 6)


def _arrange(values: Tensor, order: Tensor, pad: int, fill: float | bool) -> Tensor:
    """Sort ``(B, P, ...)`` per scene along ``order`` and append ``pad`` entries of ``fill``."""
    B, P = order.shape
    index = order.view(B, P, *([1] * (values.dim() - 2))).expand_as(values)
    arranged = values.gather(1, index)
    if pad:
        shape = (B, pad, *values.shape[2:])
        arranged = torch.cat([arranged, arranged.new_full(shape, fill)], 1)
    return arranged


def _group_bounds(pts: Tensor, mask: Tensor, angle: Tensor, defined: Tensor, n: int) -> Tensor:
    """Per group of ``n`` sorted points: one row of :data:`_LEVEL_COLUMNS` bounds."""
    grouped = pts.reshape(-1, n, 2)
    inside = mask.reshape(-1, n)
    big = torch.finfo(pts.dtype).max
    low = torch.where(inside.unsqueeze(-1), grouped, big).amin(1)
    high = torch.where(inside.unsqueeze(-1), grouped, -big).amax(1)
    occupied = inside.any(1)
    centre = torch.where(occupied.unsqueeze(-1), (low + high) / 2, 0.0)
    radius = torch.where(inside, (grouped - centre.unsqueeze(1)).norm(dim=-1), 0.0).amax(1)
    has = defined.reshape(-1, n)
    theta = angle.reshape(-1, n)
    weight = has.to(pts.dtype)
    mean = torch.atan2((theta.sin() * weight).sum(1), (theta.cos() * weight).sum(1))
    spread = torch.where(has, wrap_angle(theta - mean.unsqueeze(1)).abs(), 0.0).amax(1)
    flags = [has.any(1), (inside & ~has).any(1), occupied]
    columns = [centre[:, 0], centre[:, 1], radius, mean, spread, *(f.to(pts.dtype) for f in flags)]
    return torch.stack(columns, 1)


class _Search:
    """State of one hierarchical search (module docstring).

    Work is kept as flat lists of (row, segment) pairs rather than padded tables, so the cost
    is proportional to the candidates actually kept. A level's rows are groups of ``n`` sorted
    points; the pairs of one row may be processed in different chunks: a partial minimum only
    loosens the culling threshold (still exact) and the final minimum is merged across chunks.
    """

    def __init__(
        self,
        points: Tensor,
        point_mask: Tensor,
        seg_start: Tensor,
        seg_end: Tensor,
        seg_mask: Tensor,
        dead_zone: float,
        slack: float,
        pair_cost: PairCost | None,
        heading: HeadingTerm | None,
        group_sizes: tuple[int, ...],
        budget: int,
    ) -> None:
        self.device = points.device
        self.B, self.P = points.shape[:2]
        self.E = seg_start.shape[1]
        self.dead_zone = dead_zone
        self.slack = slack
        self.pair_cost = pair_cost
        self.heading = heading
        self.margin = heading.margin if heading is not None else 0.0
        self.budget = max(int(budget), 1)
        self.seg_mask = seg_mask
        self.empty = self.B == 0 or self.P == 0 or self.E == 0 or not bool(seg_mask.any())
        if self.empty:
            return
        points, seg_start, seg_end = _relative_to_scene_origin(points, seg_start, seg_end, seg_mask)
        self.segments = _segment_rows(seg_start, seg_end, heading, points.dtype)
        extent = float(seg_start.abs().max()) + float(points.abs().max())
        self.tolerance = 1e-3 + 1e-5 * extent
        self._sort_points(points, point_mask, group_sizes)
        numel = self.B * self.P
        self.best_cost = torch.full((numel,), torch.inf, dtype=points.dtype, device=self.device)
        self.best_index = torch.zeros(numel, dtype=torch.int64, device=self.device)

    def _sort_points(
        self, points: Tensor, point_mask: Tensor, group_sizes: tuple[int, ...]
    ) -> None:
        """The sorted point table, its map back to the input points and the levels' bounds."""
        B, P = self.B, self.P
        order = morton_order(points, point_mask)
        unit = group_sizes[0]
        padded = -(-P // unit) * unit
        pad = padded - P
        pts = _arrange(points, order, pad, 0.0)
        mask = _arrange(point_mask, order, pad, False)
        # Sorted position j of scene b holds original point order[b, j].
        flat = order + torch.arange(B, device=self.device).unsqueeze(1) * P
        if pad:
            flat = torch.cat([flat, flat.new_zeros(B, pad)], 1)
        if self.heading is not None:
            angle = _arrange(self.heading.point_heading.to(points.dtype), order, pad, 0.0)
            defined = _arrange(self.heading.point_defined, order, pad, False) & mask
        else:
            angle = torch.zeros_like(pts[..., 0])
            defined = torch.zeros_like(mask)
        self.sizes = (padded, *group_sizes)
        # One row per sorted point: x, y, heading, heading defined, valid.
        self.point_table = torch.stack(
            [pts[..., 0], pts[..., 1], angle, defined.to(pts.dtype), mask.to(pts.dtype)], -1
        ).reshape(-1, 5)
        self.flat = flat.reshape(-1)
        self.levels = [_group_bounds(pts, mask, angle, defined, n) for n in self.sizes]

    def run(self) -> tuple[Tensor, Tensor]:
        """``index`` ``(B, P)`` of the minimising segment (0 where none) and ``found``."""
        index = torch.zeros(self.B, self.P, dtype=torch.int64, device=self.device)
        found = torch.zeros(self.B, self.P, dtype=torch.bool, device=self.device)
        if self.empty:
            return index, found
        scene, seg = self.seg_mask.nonzero(as_tuple=True)
        self._descend(0, scene, scene * self.E + seg)
        found = torch.isfinite(self.best_cost).reshape(self.B, self.P)
        index = torch.where(found, self.best_index.reshape(self.B, self.P) % self.E, 0)
        return index, found

    def _descend(self, level: int, row: Tensor, cand: Tensor) -> None:
        last = level == len(self.sizes) - 1
        fan_out = self.sizes[-1] if last else self.sizes[level] // self.sizes[level + 1]
        step = max(1, self.budget // fan_out)
        for p0 in range(0, row.shape[0], self.budget):
            chunk = slice(p0, p0 + self.budget)
            kept_row, kept_cand = self._cull(level, row[chunk], cand[chunk])
            for s0 in range(0, kept_row.shape[0], step):
                r = kept_row[s0 : s0 + step]
                c = kept_cand[s0 : s0 + step]
                if last:
                    self._evaluate(r, c)
                    continue
                children = (r * fan_out).unsqueeze(1) + torch.arange(fan_out, device=self.device)
                self._descend(
                    level + 1, children.reshape(-1), c.unsqueeze(1).expand(-1, fan_out).reshape(-1)
                )

    def _cull(self, level: int, row: Tensor, cand: Tensor) -> tuple[Tensor, Tensor]:
        """Keep the pairs whose segment can minimise the cost for some point of the row."""
        table = self.levels[level]
        bounds = table.index_select(0, row)
        seg = self.segments.index_select(0, cand)
        lower, upper = _KERNELS["bounds"](
            bounds, seg, self.dead_zone, self.slack, self.margin, self.heading is not None
        )
        best = torch.full_like(table[:, 0], torch.inf).scatter_reduce_(0, row, upper, "amin")
        keep = (lower <= best.index_select(0, row) + self.tolerance) & (bounds[:, 7] > 0)
        index = keep.nonzero().squeeze(1)
        return row.index_select(0, index), cand.index_select(0, index)

    def _evaluate(self, row: Tensor, cand: Tensor) -> None:
        """Exact cost between the points of each row and the pair's segment; merge the minima."""
        g = self.sizes[-1]
        point = ((row * g).unsqueeze(1) + torch.arange(g, device=self.device)).reshape(-1)
        pts = self.point_table.index_select(0, point).view(-1, g, 5)
        seg = self.segments.index_select(0, cand).unsqueeze(1)
        target = self.flat.index_select(0, point)
        if self.pair_cost is None:
            cost = _KERNELS["cost"](pts, seg, self.dead_zone, self.margin, self.heading is not None)
        else:
            dist_sq = squared_distance_xy(
                pts[..., 0], pts[..., 1], *(seg[..., c] for c in range(5))
            )
            cost = self.pair_cost(dist_sq, target.view(-1, g), cand.unsqueeze(1))
            cost = torch.where(pts[..., 4] > 0, cost, torch.inf)
        cost = cost.reshape(-1)
        chunk_best = torch.full_like(self.best_cost, torch.inf).scatter_reduce_(
            0, target, cost, "amin"
        )
        winner = ((cost == chunk_best.index_select(0, target)) & torch.isfinite(cost)).nonzero()
        winner = winner.squeeze(1)
        chunk_index = torch.full_like(self.best_index, -1).scatter_reduce_(
            0,
            target.index_select(0, winner),
            cand.repeat_interleave(g).index_select(0, winner),
            "amax",
        )
        better = (chunk_best < self.best_cost) & (chunk_index >= 0)
        self.best_cost = torch.where(better, chunk_best, self.best_cost)
        self.best_index = torch.where(better, chunk_index, self.best_index)
