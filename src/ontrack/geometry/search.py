"""Bounded-memory nearest-element search between query points and segments.

This is the one search mechanism behind every map query of the library (signed distance to a
drivable area or to road edges, nearest centreline point, the direction-consistency minimum). It
never materialises all point-segment pairs of a batch. Three backends
(:mod:`ontrack.geometry.backends`) give the same minimum:

- ``"numba"`` (the CPU default): one compiled kernel per scene builds a box tree over the
  segments and culls blocks of consecutive points with bounds on the cost
  (:mod:`ontrack.geometry._numba_kernels`);
- ``"triton"`` (the CUDA default with Triton installed): a tiled brute-force kernel per block of
  points (:mod:`ontrack.geometry._triton_kernels`);
- ``"torch"``: hierarchical ball culling with tensor operations on any device, and the only
  backend for a custom cost (:mod:`ontrack.geometry.culled_search`).

The search returns indices and runs without autograd: callers recompute the winning cost
differentiably (:func:`gather_elements`), so the gradient of a minimum flows through the winning
element only.
"""

from __future__ import annotations

import itertools

from torch import Tensor

from ontrack.geometry._numba_kernels import numba_nearest_elements
from ontrack.geometry.backends import Backend, ResolvedBackend, resolve_backend
from ontrack.geometry.cost_models import HeadingTerm, PairCost
from ontrack.geometry.culled_search import culled_nearest_elements

__all__ = ["gather_elements", "nearest_elements"]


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
      ``f(d) = max(d - dead_zone, 0)`` (``"torch"`` backend only).

    The backends (module docstring) give the same minimum; ``"auto"`` is chosen by
    :func:`~ontrack.geometry.resolve_backend`. Nothing of size points x segments is held.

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

    Raises:
        ValueError: for group sizes that are not decreasing divisors, both ``pair_cost`` and
            ``heading``, or a backend that cannot run these tensors or this cost.
    """
    sizes = tuple(int(g) for g in group_sizes)
    if not sizes or any(g < 1 for g in sizes) or any(a % b for a, b in itertools.pairwise(sizes)):
        raise ValueError(f"group_sizes: expected decreasing divisors, got {group_sizes}")
    if pair_cost is not None and heading is not None:
        raise ValueError("pair_cost and heading are exclusive")
    chosen = resolve_backend(backend, points.device, custom_cost=pair_cost is not None)
    if chosen == "torch":
        return culled_nearest_elements(
            points,
            point_mask,
            seg_start,
            seg_end,
            seg_mask,
            dead_zone=dead_zone,
            slack=slack,
            pair_cost=pair_cost,
            heading=heading,
            group_sizes=sizes,
            budget=budget,
        )
    return _compiled_nearest_elements(
        chosen, points, point_mask, seg_start, seg_end, seg_mask, dead_zone, heading
    )


def _compiled_nearest_elements(
    backend: ResolvedBackend,
    points: Tensor,
    point_mask: Tensor,
    seg_start: Tensor,
    seg_end: Tensor,
    seg_mask: Tensor,
    dead_zone: float,
    heading: HeadingTerm | None,
) -> tuple[Tensor, Tensor]:
    """:func:`nearest_elements` on the numba or triton backend (built-in cost models)."""
    if backend == "numba":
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
