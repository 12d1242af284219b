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

from collections.abc import Callable

import torch
from torch import Tensor

from ontrack.geometry.segments import segment_terms, squared_distance_xy

#: ``pair_cost(dist_sq, point_flat, segment_flat) -> cost``: ``dist_sq`` is ``(R, g, K)`` squared
#: point-segment distances; ``point_flat`` ``(R, g)`` indexes the flattened ``(B * P)`` points and
#: ``segment_flat`` ``(R, K)`` the flattened ``(B * E)`` segments, so a cost can gather per-point
#: and per-segment features. Padding entries hold index 0 and are masked afterwards.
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
    if not sizes or any(g < 1 for g in sizes) or any(a % b for a, b in zip(sizes, sizes[1:])):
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
    """State of one hierarchical search (see :func:`nearest_elements`)."""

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
        self.index = torch.zeros(self.B, self.P, dtype=torch.int64, device=self.device)
        self.found = torch.zeros(self.B, self.P, dtype=torch.bool, device=self.device)
        self.dead_zone = dead_zone
        self.slack = slack
        self.pair_cost = pair_cost
        self.group_sizes = group_sizes
        self.budget = budget
        if self.B == 0 or self.P == 0 or self.E == 0:
            self.empty = True
            return
        self.empty = False
        # Work relative to a per-scene origin: float32 keeps its precision in city coordinates.
        seg_count = seg_mask.sum(1, keepdim=True).clamp_min(1).unsqueeze(-1)
        origin = torch.where(seg_mask.unsqueeze(-1), seg_start, 0.0).sum(1, keepdim=True) / seg_count
        self.points = points - origin
        self.point_mask = point_mask
        seg_start = seg_start - origin
        seg_end = seg_end - origin
        self.terms = tuple(t.reshape(-1) for t in segment_terms(seg_start, seg_end))
        self.seg_mask = seg_mask.reshape(-1)
        extent = float(seg_start.abs().max()) + float(self.points.abs().max())
        self.tolerance = 1e-3 + 1e-5 * extent

    def run(self) -> tuple[Tensor, Tensor]:
        if self.empty:
            return self.index, self.found
        B, P, E = self.B, self.P, self.E
        order = morton_order(self.points, self.point_mask)
        unit = self.group_sizes[0]
        padded = -(-P // unit) * unit
        pad = padded - P
        pts = self.points.gather(1, order.unsqueeze(-1).expand(B, P, 2))
        mask = self.point_mask.gather(1, order)
        flat = order + torch.arange(B, device=self.device).unsqueeze(1) * P
        if pad:
            pts = torch.cat([pts, pts.new_zeros(B, pad, 2)], 1)
            mask = torch.cat([mask, mask.new_zeros(B, pad)], 1)
            flat = torch.cat([flat, flat.new_zeros(B, pad)], 1)
        pool = torch.arange(E, device=self.device) + torch.arange(B, device=self.device).unsqueeze(
            1
        ) * E
        pool_valid = self.seg_mask.reshape(B, E)
        self._descend(0, pts, mask, flat, pool, pool_valid)
        return self.index, self.found

    def _descend(
        self,
        level: int,
        pts: Tensor,
        mask: Tensor,
        flat: Tensor,
        pool: Tensor,
        pool_valid: Tensor,
    ) -> None:
        """Cull ``pool`` for each row of points, then split rows or evaluate exactly."""
        rows, n = mask.shape
        block = max(1, self.budget // max(pool.shape[1], 1))
        for r0 in range(0, rows, block):
            r = slice(r0, min(rows, r0 + block))
            kept, kept_valid = self._cull(pts[r], mask[r], pool[r], pool_valid[r])
            if kept.shape[1] == 0:
                continue
            if level == len(self.group_sizes):
                self._evaluate(pts[r], mask[r], flat[r], kept, kept_valid)
                continue
            child = self.group_sizes[level]
            split = n // child
            child_rows = kept.shape[0] * split
            self._descend(
                level + 1,
                pts[r].reshape(child_rows, child, 2),
                mask[r].reshape(child_rows, child),
                flat[r].reshape(child_rows, child),
                kept.repeat_interleave(split, 0),
                kept_valid.repeat_interleave(split, 0),
            )

    def _cull(
        self, pts: Tensor, mask: Tensor, pool: Tensor, pool_valid: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Keep, per row, the pool entries that can minimise the cost for some point of the row."""
        big = torch.finfo(pts.dtype).max
        inside = mask.unsqueeze(-1)
        low = torch.where(inside, pts, big).amin(1)
        high = torch.where(inside, pts, -big).amax(1)
        occupied = mask.any(1)
        centre = torch.where(occupied.unsqueeze(-1), (low + high) / 2, 0.0)
        radius = torch.where(mask, (pts - centre.unsqueeze(1)).norm(dim=-1), 0.0).amax(1)
        dist = squared_distance_xy(
            centre[:, 0:1], centre[:, 1:2], *(t[pool] for t in self.terms)
        ).sqrt_()
        usable = pool_valid & occupied.unsqueeze(1)
        dist = torch.where(usable, dist, torch.inf)
        nearest = dist.amin(1)
        threshold = torch.clamp(nearest + radius, min=self.dead_zone) + radius + self.slack
        keep = usable & (dist <= (threshold + self.tolerance).unsqueeze(1))
        counts = keep.sum(1)
        width = int(counts.max()) if counts.numel() else 0
        if width == 0:
            return pool[:, :0], pool_valid[:, :0]
        position = torch.where(keep, keep.cumsum(1) - 1, width)
        table = torch.zeros(pool.shape[0], width + 1, dtype=pool.dtype, device=self.device)
        table.scatter_(1, position, pool)
        kept_valid = torch.arange(width, device=self.device).unsqueeze(0) < counts.unsqueeze(1)
        return table[:, :width], kept_valid

    def _evaluate(
        self, pts: Tensor, mask: Tensor, flat: Tensor, cand: Tensor, cand_valid: Tensor
    ) -> None:
        """Exact cost between each point and its row's candidates; record the minimiser."""
        dist_sq = squared_distance_xy(
            pts[..., 0:1], pts[..., 1:2], *(t[cand].unsqueeze(1) for t in self.terms)
        )
        cost = dist_sq if self.pair_cost is None else self.pair_cost(dist_sq, flat, cand)
        cost = torch.where(cand_valid.unsqueeze(1), cost, torch.inf)
        best_cost, best = cost.min(2)
        winner = cand.gather(1, best) % self.E
        ok = mask & torch.isfinite(best_cost)
        target = flat[ok]
        self.index.view(-1)[target] = winner[ok]
        self.found.view(-1)[target] = True
