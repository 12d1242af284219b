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

Costs have the form ``max(d - dead_zone, 0) + extra`` with ``d`` the point-segment distance. The
``extra`` part is either bounded by a constant ``slack`` (any ``pair_cost``), or the built-in
heading term of :class:`HeadingTerm`, whose bounds per group come from the arc that encloses the
group's headings: a segment is kept for a group iff its lower bound over the group does not
exceed the smallest upper bound of any segment.

That is the ``"torch"`` backend (any device). On CPU the default is the ``"numba"`` backend: the
same bounds fused into one compiled kernel per scene, over a box tree of the segments
(:mod:`ontrack.geometry._numba_kernels`). On CUDA the default is the ``"triton"`` backend when
Triton is installed (``pip install "ontrack[gpu]"``): a tiled brute-force kernel per block of
points (:mod:`ontrack.geometry._triton_kernels`).

The search returns indices and runs without autograd: callers recompute the winning cost
differentiably, so the gradient of a minimum flows through the winning element only.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import os
from collections.abc import Callable
from typing import Any, Literal, NamedTuple

import torch
from torch import Tensor

from ontrack.geometry._numba_kernels import numba_nearest_elements
from ontrack.geometry.frames import wrap_angle
from ontrack.geometry.segments import segment_terms, squared_distance_xy


class HeadingTerm(NamedTuple):
    """Heading part of a cost: ``max(|wrap(segment_heading - point_heading)| - margin, 0)``.

    It is 0 for points whose heading is not ``defined``.

    Attributes:
        point_heading: ``(B, P)`` radians.
        point_defined: ``(B, P)`` bool.
        segment_heading: ``(B, E)`` radians.
        margin: free deviation, radians.
    """

    point_heading: Tensor
    point_defined: Tensor
    segment_heading: Tensor
    margin: float


#: ``pair_cost(dist_sq, point_flat, segment_flat) -> cost``: ``dist_sq`` is ``(N, g)`` squared
#: point-segment distances for ``N`` candidate pairs of ``g`` points each; ``point_flat`` ``(N, g)``
#: indexes the flattened ``(B * P)`` points and ``segment_flat`` ``(N, 1)`` the flattened
#: ``(B * E)`` segments, so a cost can gather per-point and per-segment features. Entries of
#: padding points are masked afterwards.
PairCost = Callable[[Tensor, Tensor, Tensor], Tensor]

#: Implementation of :func:`nearest_elements`.
Backend = Literal["auto", "numba", "torch", "triton"]
#: A backend that :func:`resolve_backend` can choose.
ResolvedBackend = Literal["numba", "torch", "triton"]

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
    heading: HeadingTerm | None = None,
    group_sizes: tuple[int, ...] = (64, 8),
    budget: int = 1 << 20,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor]:
    """Index of the segment minimising a distance-based cost, for every query point.

    Three cost models, all exact (the returned index is a true minimiser; ties are broken
    arbitrarily):

    - default: the Euclidean distance (ranked by its square);
    - ``heading``: ``max(d - dead_zone, 0) + heading term`` (see :class:`HeadingTerm`);
    - ``pair_cost``: any cost that lies in ``[f(d), f(d) + slack]`` with
      ``f(d) = max(d - dead_zone, 0)``.

    Three backends give the same minimum:

    - ``"numba"``: CPU only, built-in cost models only. One compiled kernel per scene builds a
      box tree over the segments and applies the same bounds to blocks of consecutive points
      (:mod:`ontrack.geometry._numba_kernels`); nothing of size points x segments is held;
    - ``"torch"``: tensor operations on any device. Culling is hierarchical: the points of a
      whole scene first, then groups of ``group_sizes[0]`` Morton-ordered points, then groups of
      ``group_sizes[1]`` inside those, and so on; each level only looks at the candidates its
      parent kept;
    - ``"triton"``: CUDA tensors (or CPU tensors in Triton's interpreter, ``TRITON_INTERPRET=1``),
      built-in cost models only. A tiled brute-force kernel: each program keeps the running
      minimum of a block of points over the scene's segments; no pair is written to memory and
      nothing synchronises with the host.

    ``"auto"`` takes ``"numba"`` for CPU tensors without ``pair_cost``, ``"triton"`` for CUDA
    tensors without ``pair_cost`` when Triton is installed, and ``"torch"`` otherwise; the
    environment variable ``ONTRACK_SEARCH_BACKEND`` (``torch``, ``numba`` or ``triton``)
    overrides it.

    Args:
        points: ``(B, P, 2)`` query points (metres).
        point_mask: ``(B, P)`` validity of the points.
        seg_start: ``(B, E, 2)`` segment starts.
        seg_end: ``(B, E, 2)`` segment ends; zero-length segments are points.
        seg_mask: ``(B, E)`` validity of the segments.
        dead_zone: distance below which the cost's distance part is 0.
        slack: largest cost of ``pair_cost`` not explained by the distance.
        pair_cost: optional exact cost, see :data:`PairCost`.
        heading: optional built-in heading term (exclusive with ``pair_cost``).
        group_sizes: decreasing group sizes, each dividing the previous one (torch backend).
        budget: largest number of pairs held at once per level (torch backend; bounds peak
            memory).
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"triton"``.

    Returns:
        ``index`` ``(B, P)`` int64 into ``E`` (0 where not found) and ``found`` ``(B, P)`` bool,
        False for invalid points and for scenes without valid segments.
    """
    sizes = tuple(int(g) for g in group_sizes)
    if not sizes or any(g < 1 for g in sizes) or any(a % b for a, b in itertools.pairwise(sizes)):
        raise ValueError(f"group_sizes: expected decreasing divisors, got {group_sizes}")
    if pair_cost is not None and heading is not None:
        raise ValueError("pair_cost and heading are exclusive")
    chosen = resolve_backend(backend, points.device, custom_cost=pair_cost is not None)
    if chosen in ("numba", "triton"):
        if chosen == "numba":
            kernel = numba_nearest_elements
        else:
            from ontrack.geometry._triton_kernels import triton_nearest_elements as kernel
        return kernel(
            points,
            point_mask,
            seg_start,
            seg_end,
            seg_mask,
            dead_zone=dead_zone,
            point_heading=None if heading is None else heading.point_heading,
            point_defined=None if heading is None else heading.point_defined,
            segment_heading=None if heading is None else heading.segment_heading,
            margin=0.0 if heading is None else heading.margin,
        )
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
            sizes,
            budget,
        )
        return search.run()


def fused_direction_costs(
    point_state: Tensor,
    point_mask: Tensor,
    heading: HeadingTerm,
    elements: Tensor,
    element_mask: Tensor,
    dead_zone: float,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The heading cost model's minimum per point with its gradient, from one compiled pass.

    The cost of :func:`nearest_elements` with ``heading`` and ``dead_zone``, against point
    elements (centreline points): ``min_c max(|p - c| - dead_zone, 0) + heading term``.

    Args:
        point_state: ``(B, P, 3)`` ``x, y, heading`` per point (the heading is
            ``heading.point_heading``, repeated here so that its gradient comes back).
        point_mask: ``(B, P)`` validity of the points.
        heading: the heading term (``point_defined``, ``segment_heading``, ``margin``).
        elements: ``(B, E, 2)`` the element points.
        element_mask: ``(B, E)`` their validity.
        dead_zone: metres of free distance.
        backend: as for :func:`nearest_elements`.

    Returns:
        ``cost`` ``(B, P)`` (0 where not found), ``gradient`` ``(B, P, 3)`` w.r.t. ``x, y,
        heading``, ``found`` ``(B, P)`` and ``index`` ``(B, P)``.

    Raises:
        ValueError: for the ``"torch"`` backend, which has no fused kernel (search with
            :func:`nearest_elements` and recompute the winner's cost instead).
    """
    chosen = resolve_backend(backend, point_state.device)
    if chosen == "torch":
        raise ValueError("backend 'torch' has no fused direction kernel: use nearest_elements")
    if chosen == "numba":
        from ontrack.geometry._numba_kernels import numba_direction_costs

        return numba_direction_costs(
            point_state,
            point_mask,
            heading.point_defined,
            elements,
            element_mask,
            heading.segment_heading,
            dead_zone,
            heading.margin,
        )
    from ontrack.geometry._triton_kernels import triton_direction_costs

    return triton_direction_costs(
        point_state,
        point_mask,
        heading.point_defined,
        elements,
        elements,
        element_mask,
        heading.segment_heading,
        dead_zone,
        heading.margin,
    )


def fused_direction_sums(
    pred: Tensor,
    valid: Tensor,
    start: Tensor | None,
    min_step: float,
    elements: Tensor,
    element_mask: Tensor,
    element_heading: Tensor,
    dead_zone: float,
    margin: float,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor, Tensor]:
    """The direction-consistency loss per mode and its gradient, headings included, in one pass.

    See :func:`ontrack.geometry._numba_kernels.numba_direction_sums` for the contract (the
    headings of :func:`ontrack.losses.step_headings`; ``start`` gets no gradient).

    Returns:
        ``sums`` ``(B, M)``, ``gradient`` ``(B, M, T, 2)`` w.r.t. ``pred`` and ``valid`` ``(B, M)``.

    Raises:
        ValueError: for a backend other than ``"numba"`` (the others search with
            :func:`fused_direction_costs` or :func:`nearest_elements` per point).
    """
    if resolve_backend(backend, pred.device) != "numba":
        raise ValueError("fused_direction_sums: numba backend only (CPU tensors)")
    from ontrack.geometry._numba_kernels import numba_direction_sums

    return numba_direction_sums(
        pred, valid, start, min_step, elements, element_mask, element_heading, dead_zone, margin
    )


def gather_elements(values: Tensor, index: Tensor) -> Tensor:
    """Per-point features of the elements :func:`nearest_elements` chose.

    This is the one place that reads winners back, so that a batch in which no scene has any
    element (``E == 0``: no centreline, an empty drivable area) works like a batch with some
    empty scenes: the search marks those points not ``found`` and their features are zeros.

    Args:
        values: ``(B, E, *F)`` per-element features (coordinates, headings, flags).
        index: ``(B, P)`` int64 element index per point, from :func:`nearest_elements`.

    Returns:
        ``(B, P, *F)``; zeros where ``E == 0``. Gradients flow to ``values`` through the
        gathered entries.
    """
    if values.shape[1] == 0:
        return values.new_zeros(*index.shape, *values.shape[2:])
    feature_dims = values.shape[2:]
    expanded = index.view(*index.shape, *([1] * len(feature_dims))).expand(
        *index.shape, *feature_dims
    )
    return values.gather(1, expanded)


def triton_installed() -> bool:
    """Whether the optional ``triton`` package (``ontrack[gpu]``) can be imported."""
    return importlib.util.find_spec("triton") is not None


def triton_interpreted() -> bool:
    """Whether Triton kernels run in its CPU interpreter (``TRITON_INTERPRET=1``)."""
    return os.environ.get("TRITON_INTERPRET", "") not in ("", "0")


def resolve_backend(
    backend: str, device: torch.device, *, custom_cost: bool = False
) -> ResolvedBackend:
    """The backend that ``backend`` means for tensors on ``device`` (see :func:`nearest_elements`).

    Raises:
        ValueError: for an unknown name, ``"numba"`` off the CPU, ``"triton"`` without Triton
            or on a device it cannot run on, or either of them with a custom cost.
    """
    requested = os.environ.get("ONTRACK_SEARCH_BACKEND", "") if backend == "auto" else backend
    if requested not in ("", "auto", "torch", "numba", "triton"):
        raise ValueError(
            f"backend: expected 'auto', 'torch', 'numba' or 'triton', got {requested!r}"
        )
    if requested == "numba":
        if device.type != "cpu" or custom_cost:
            raise ValueError("backend 'numba' needs CPU tensors and a built-in cost model")
        return "numba"
    if requested == "triton":
        if custom_cost:
            raise ValueError("backend 'triton' needs a built-in cost model")
        if not triton_installed():
            raise ValueError("backend 'triton' needs Triton: pip install \"ontrack[gpu]\"")
        if device.type != "cuda" and not (device.type == "cpu" and triton_interpreted()):
            raise ValueError(
                f"backend 'triton' needs CUDA tensors (got {device.type}), or CPU tensors with "
                "TRITON_INTERPRET=1 (Triton's interpreter)"
            )
        return "triton"
    if requested == "torch" or custom_cost:
        return "torch"
    if device.type == "cpu":
        return "numba"
    if device.type == "cuda" and triton_installed():
        return "triton"
    return "torch"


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
        self.budget = max(int(budget), 1)
        self.seg_mask = seg_mask
        self.empty = self.B == 0 or self.P == 0 or self.E == 0 or not bool(seg_mask.any())
        if self.empty:
            return
        B, P = self.B, self.P
        # Work relative to a per-scene origin: float32 keeps its precision in city coordinates.
        seg_count = seg_mask.sum(1, keepdim=True).clamp_min(1).unsqueeze(-1)
        origin = torch.where(seg_mask.unsqueeze(-1), seg_start, 0.0).sum(1, keepdim=True)
        origin = origin / seg_count
        points = points - origin
        seg_start = seg_start - origin
        seg_end = seg_end - origin
        seg_heading = (
            heading.segment_heading.to(points.dtype)
            if heading is not None
            else torch.zeros_like(seg_start[..., 0])
        )
        # One row per segment: ax, ay, dx, dy, 1/|d|^2, heading (one gather fetches them all).
        self.segments = torch.stack([*segment_terms(seg_start, seg_end), seg_heading], -1)
        self.segments = self.segments.reshape(-1, 6)
        extent = float(seg_start.abs().max()) + float(points.abs().max())
        self.tolerance = 1e-3 + 1e-5 * extent

        order = morton_order(points, point_mask)
        unit = group_sizes[0]
        padded = -(-P // unit) * unit
        pad = padded - P

        def arrange(values: Tensor, fill: float | bool) -> Tensor:
            """Sort per scene along the Morton order and pad to a multiple of the group size."""
            index = order.view(B, P, *([1] * (values.dim() - 2))).expand_as(values)
            arranged = values.gather(1, index)
            if pad:
                shape = (B, pad, *values.shape[2:])
                arranged = torch.cat([arranged, arranged.new_full(shape, fill)], 1)
            return arranged

        pts = arrange(points, 0.0)
        mask = arrange(point_mask, False)
        # Sorted position j of scene b holds original point order[b, j].
        flat = order + torch.arange(B, device=self.device).unsqueeze(1) * P
        if pad:
            flat = torch.cat([flat, flat.new_zeros(B, pad)], 1)
        self.heading = heading
        if heading is not None:
            angle = arrange(heading.point_heading.to(points.dtype), 0.0)
            defined = arrange(heading.point_defined, False) & mask
        else:
            angle = torch.zeros_like(pts[..., 0])
            defined = torch.zeros_like(mask)
        self.sizes = (padded, *group_sizes)
        # One row per sorted point: x, y, heading, heading defined, valid.
        self.point_table = torch.stack(
            [pts[..., 0], pts[..., 1], angle, defined.to(pts.dtype), mask.to(pts.dtype)], -1
        ).reshape(-1, 5)
        self.flat = flat.reshape(-1)
        self.levels = [self._bounds(pts, mask, angle, defined, n) for n in self.sizes]
        numel = B * P
        self.best_cost = torch.full((numel,), torch.inf, dtype=points.dtype, device=self.device)
        self.best_index = torch.zeros(numel, dtype=torch.int64, device=self.device)

    def _bounds(self, pts: Tensor, mask: Tensor, angle: Tensor, defined: Tensor, n: int) -> Tensor:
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
        columns = [
            centre[:, 0],
            centre[:, 1],
            radius,
            mean,
            spread,
            *(f.to(pts.dtype) for f in flags),
        ]
        return torch.stack(columns, 1)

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
        margin = self.heading.margin if self.heading is not None else 0.0
        lower, upper = _KERNELS["bounds"](
            bounds, seg, self.dead_zone, self.slack, margin, self.heading is not None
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
            margin = self.heading.margin if self.heading is not None else 0.0
            cost = _KERNELS["cost"](pts, seg, self.dead_zone, margin, self.heading is not None)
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
