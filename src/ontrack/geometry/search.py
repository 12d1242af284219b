"""Bounded-memory nearest-element search between query points and segments.

This is the one search mechanism behind every map query of the library (signed distance to a
drivable area or to road edges, nearest centreline point, the direction-consistency minimum). It
never materialises all point-segment pairs of a batch:

1. Points of each scene are ordered along a Morton (Z-order) curve and cut into groups of
   ``group_size`` spatial neighbours, each bounded by a ball (centre ``c``, radius ``r``).
2. For every group the distance from ``c`` to every segment of its scene is computed
   (``points / group_size x segments`` pairs) and only segments that can still be the minimiser
   for some point of the group are kept: with ``d*`` the smallest centre distance, a segment at
   centre distance ``d`` is kept iff ``d <= max(d* + r, dead_zone) + r + slack`` (triangle
   inequality; see :func:`nearest_elements` for the cost model this bound assumes).
3. The exact cost is evaluated only between each point and its group's candidates, in chunks of
   at most ``budget`` pairs.

The search returns indices and runs without autograd: callers recompute the winning cost
differentiably, so the gradient of a minimum flows through the winning element only.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import torch
from torch import Tensor

from ontrack.geometry.segments import segment_terms, squared_distance_xy

#: ``pair_cost(dist_sq, point_flat, segment_flat) -> cost``: ``dist_sq`` is ``(N, g)`` squared
#: point-segment distances for ``N`` candidate pairs of ``g`` points each; ``point_flat`` ``(N, g)``
#: indexes the flattened ``(B * P)`` points and ``segment_flat`` ``(N, 1)`` the flattened
#: ``(B * E)`` segments, so a cost can gather per-point and per-segment features. Entries of
#: padding points are masked afterwards.
PairCost = Callable[[Tensor, Tensor, Tensor], Tensor]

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


def nearest_elements(
    points: Tensor,
    point_mask: Tensor,
    seg_start: Tensor,
    seg_end: Tensor,
    seg_mask: Tensor,
    *,
    dead_zone: float = 0.0,
    slack: float = 0.0,
    pair_cost: PairCost | None = None,
    group_sizes: tuple[int, ...] = (64, 8),
    budget: int = 1 << 20,
) -> tuple[Tensor, Tensor]:
    """Index of the segment minimising a distance-based cost, for every query point.

    The cost of a (point, segment) pair must lie in ``[f(d), f(d) + slack]`` where ``d`` is their
    Euclidean distance and ``f(d) = max(d - dead_zone, 0)``; the plain distance (the default,
    ``pair_cost=None`` ranks by squared distance) has ``dead_zone = slack = 0``. Under that
    assumption the candidate culling is exact: the returned index is a true minimiser (ties are
    broken arbitrarily).

    Culling is hierarchical: the points of a whole scene first, then groups of
    ``group_sizes[0]`` Morton-ordered points, then groups of ``group_sizes[1]`` inside those, and
    so on; each level only looks at the candidates its parent kept.

    Args:
        points: ``(B, P, 2)`` query points (metres).
        point_mask: ``(B, P)`` validity of the points.
        seg_start: ``(B, E, 2)`` segment starts.
        seg_end: ``(B, E, 2)`` segment ends; zero-length segments are points.
        seg_mask: ``(B, E)`` validity of the segments.
        dead_zone: distance below which the cost's distance part is 0.
        slack: largest cost not explained by the distance.
        pair_cost: optional exact cost, see :data:`PairCost`.
        group_sizes: decreasing group sizes, each dividing the previous one.
        budget: largest number of pairs held at once per level (bounds peak memory).

    Returns:
        ``index`` ``(B, P)`` int64 into ``E`` (0 where not found) and ``found`` ``(B, P)`` bool,
        False for invalid points and for scenes without valid segments.
    """
    sizes = tuple(int(g) for g in group_sizes)
    if not sizes or any(g < 1 for g in sizes) or any(a % b for a, b in itertools.pairwise(sizes)):
        raise ValueError(f"group_sizes: expected decreasing divisors, got {group_sizes}")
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
            sizes,
            budget,
        )
        return search.run()


class _Search:
    """State of one hierarchical search (see :func:`nearest_elements`).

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
        group_sizes: tuple[int, ...],
        budget: int,
    ) -> None:
        self.device = points.device
        self.B, self.P = points.shape[:2]
        self.E = seg_start.shape[1]
        self.dead_zone = dead_zone
        self.slack = slack
        self.pair_cost = pair_cost
        self.budget = max(int(budget), 1)
        self.seg_mask = seg_mask
        self.empty = self.B == 0 or self.P == 0 or self.E == 0 or not bool(seg_mask.any())
        if self.empty:
            return
        B, P = self.B, self.P
        # Work relative to a per-scene origin: float32 keeps its precision in city coordinates.
        seg_count = seg_mask.sum(1, keepdim=True).clamp_min(1).unsqueeze(-1)
        origin = (
            torch.where(seg_mask.unsqueeze(-1), seg_start, 0.0).sum(1, keepdim=True) / seg_count
        )
        points = points - origin
        seg_start = seg_start - origin
        seg_end = seg_end - origin
        self.terms = tuple(t.reshape(-1) for t in segment_terms(seg_start, seg_end))
        extent = float(seg_start.abs().max()) + float(points.abs().max())
        self.tolerance = 1e-3 + 1e-5 * extent

        order = morton_order(points, point_mask)
        unit = group_sizes[0]
        padded = -(-P // unit) * unit
        pts = points.gather(1, order.unsqueeze(-1).expand(B, P, 2))
        mask = point_mask.gather(1, order)
        flat = order + torch.arange(B, device=self.device).unsqueeze(1) * P
        if padded > P:
            pad = padded - P
            pts = torch.cat([pts, pts.new_zeros(B, pad, 2)], 1)
            mask = torch.cat([mask, mask.new_zeros(B, pad)], 1)
            flat = torch.cat([flat, flat.new_zeros(B, pad)], 1)
        self.sizes = (padded, *group_sizes)
        self.points = pts.reshape(-1, 2)
        self.mask = mask.reshape(-1)
        self.flat = flat.reshape(-1)
        self.levels = [self._row_balls(pts, mask, n) for n in self.sizes]
        numel = B * P
        self.best_cost = torch.full((numel,), torch.inf, dtype=points.dtype, device=self.device)
        self.best_index = torch.zeros(numel, dtype=torch.int64, device=self.device)

    def _row_balls(self, pts: Tensor, mask: Tensor, n: int) -> tuple[Tensor, Tensor, Tensor]:
        """Bounding ball (centre, radius) and occupancy of every group of ``n`` sorted points."""
        grouped = pts.reshape(-1, n, 2)
        inside = mask.reshape(-1, n)
        big = torch.finfo(pts.dtype).max
        low = torch.where(inside.unsqueeze(-1), grouped, big).amin(1)
        high = torch.where(inside.unsqueeze(-1), grouped, -big).amax(1)
        occupied = inside.any(1)
        centre = torch.where(occupied.unsqueeze(-1), (low + high) / 2, 0.0)
        radius = torch.where(inside, (grouped - centre.unsqueeze(1)).norm(dim=-1), 0.0).amax(1)
        return centre, radius, occupied

    def run(self) -> tuple[Tensor, Tensor]:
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
            kept_row, kept_cand = self._cull(
                level, row[p0 : p0 + self.budget], cand[p0 : p0 + self.budget]
            )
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
        centre, radius, occupied = self.levels[level]
        keep = occupied[row]
        row, cand = row[keep], cand[keep]
        c = centre[row]
        dist = squared_distance_xy(c[:, 0], c[:, 1], *(t[cand] for t in self.terms)).sqrt_()
        nearest = torch.full_like(radius, torch.inf).scatter_reduce_(0, row, dist, "amin")
        r = radius[row]
        threshold = torch.clamp(nearest[row] + r, min=self.dead_zone) + r + self.slack
        keep = dist <= threshold + self.tolerance
        return row[keep], cand[keep]

    def _evaluate(self, row: Tensor, cand: Tensor) -> None:
        """Exact cost between the points of each row and the pair's segment; merge the minima."""
        g = self.sizes[-1]
        point = (row * g).unsqueeze(1) + torch.arange(g, device=self.device)
        pts = self.points[point]
        dist_sq = squared_distance_xy(
            pts[..., 0], pts[..., 1], *(t[cand].unsqueeze(1) for t in self.terms)
        )
        flat = self.flat[point]
        cost = (
            dist_sq if self.pair_cost is None else self.pair_cost(dist_sq, flat, cand.unsqueeze(1))
        )
        cost = torch.where(self.mask[point], cost, torch.inf)
        target = flat.reshape(-1)
        cost = cost.reshape(-1)
        chunk_best = torch.full_like(self.best_cost, torch.inf).scatter_reduce_(
            0, target, cost, "amin"
        )
        winner = cost == chunk_best[target]
        winner &= torch.isfinite(cost)
        chunk_index = torch.full_like(self.best_index, -1).scatter_reduce_(
            0, target[winner], cand.unsqueeze(1).expand(-1, g).reshape(-1)[winner], "amax"
        )
        better = (chunk_best < self.best_cost) & (chunk_index >= 0)
        self.best_cost = torch.where(better, chunk_best, self.best_cost)
        self.best_index = torch.where(better, chunk_index, self.best_index)
