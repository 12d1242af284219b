"""Exact signed distance to oriented edges (road on the left), differentiable in the points.

Two operations, each with every backend of :mod:`ontrack.geometry.backends`:
:func:`signed_distance_to_edges` per point, and :func:`hinge_sums`, the offroad hinge
``max(phi + margin, 0)`` summed over each trajectory (one fused pass on the compiled backends).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ontrack.geometry._numba_kernels import numba_hinge_sums, numba_signed_distance
from ontrack.geometry.autograd import with_precomputed_gradient
from ontrack.geometry.backends import Backend, resolve_backend
from ontrack.geometry.search import gather_elements, nearest_elements
from ontrack.geometry.segments import cross2, projection_parameter, safe_norm

__all__ = ["EdgeDistance", "hinge_sums", "signed_distance_to_edges"]


class EdgeDistance(NamedTuple):
    """Result of :func:`signed_distance_to_edges`.

    Attributes:
        distance: ``(B, P)`` signed distance, metres: negative on the road side (left of the
            nearest edge), positive outside; 0 where ``valid`` is False.
        valid: ``(B, P)`` False for masked points and scenes without edges.
        edge: ``(B, P)`` index of the nearest edge (0 where not valid).
    """

    distance: Tensor
    valid: Tensor
    edge: Tensor


def signed_distance_to_edges(
    points: Tensor,
    point_mask: Tensor,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
    *,
    group_sizes: tuple[int, ...] = (64, 8),
    backend: Backend = "auto",
) -> EdgeDistance:
    """Signed distance from points to oriented edges with vertex pseudo-normals.

    Contract:
        - magnitude: Euclidean distance to the nearest edge (exact, no rasterisation);
        - sign: from the nearest edge only. When the nearest point is inside the edge the sign is
          the side of its line (left = road = negative). When it is a vertex, the sign is that of
          ``(p - v) . n_v`` with ``n_v`` the vertex pseudo-normal, so every edge sharing the vertex
          gives the same answer. A point exactly on the boundary gets 0;
        - gradient (w.r.t. ``points`` only): the outward unit normal of the nearest edge when the
          nearest point is interior (also on the boundary itself), ``sign * (p - v) / |p - v|``
          at a vertex, 0 exactly on a vertex; never NaN. Edges are not differentiated;
        - zero-length edges never win over their neighbours and produce no NaN;
        - memory grows with points + edges (see :mod:`ontrack.geometry.search`);
        - backends (:mod:`ontrack.geometry.backends`): the numba CPU backend and the triton
          CUDA backend compute the distance and its gradient in one kernel and hand them to
          autograd through a custom function; the torch backend recomputes the winning edge's
          distance with tensor operations. All give the same values and gradients.

    Args:
        points: ``(B, P, 2)`` query points.
        point_mask: ``(B, P)`` validity of the points.
        start: ``(B, E, 2)`` edge starts.
        end: ``(B, E, 2)`` edge ends.
        start_normal: ``(B, E, 2)`` pseudo-normals at the starts.
        end_normal: ``(B, E, 2)`` pseudo-normals at the ends.
        edge_mask: ``(B, E)`` validity of the edges.
        group_sizes: culling group sizes of the search (torch backend).
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"triton"``.

    Returns:
        :class:`EdgeDistance`.
    """
    edges = (start, end, start_normal, end_normal, edge_mask)
    chosen = resolve_backend(backend, points.device)
    if chosen == "torch":
        return _searched_signed_distance(points, point_mask, *edges, group_sizes)
    if chosen == "triton":
        from ontrack.geometry._triton_kernels import triton_signed_distance as kernel
    else:
        kernel = numba_signed_distance
    distance, valid, index = with_precomputed_gradient(kernel, points, point_mask, *edges)
    return EdgeDistance(distance, valid, index)


def _searched_signed_distance(
    points: Tensor,
    point_mask: Tensor,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
    group_sizes: tuple[int, ...],
) -> EdgeDistance:
    """The torch backend: search the nearest edge, then recompute its signed distance."""
    index, valid = nearest_elements(
        points, point_mask, start, end, edge_mask, group_sizes=group_sizes, backend="torch"
    )
    a = gather_elements(start, index)
    b = gather_elements(end, index)
    # Relative coordinates keep float32 accurate far from the map origin.
    rel = points - a
    edge = b - a
    with torch.no_grad():
        t = projection_parameter(rel, torch.zeros_like(edge), edge)
        length = edge.norm(dim=-1)
        interior = (t > 0) & (t < 1) & (length > 0)
        at_start = t <= 0
        vertex_normal = torch.where(
            at_start.unsqueeze(-1),
            gather_elements(start_normal, index),
            gather_elements(end_normal, index),
        )
    unit = edge / torch.where(length > 0, length, 1.0).unsqueeze(-1)
    perpendicular = -cross2(unit, rel)
    from_vertex = torch.where(at_start.unsqueeze(-1), rel, points - b)
    vertex_side = (from_vertex * vertex_normal).sum(-1)
    vertex_sign = torch.where(vertex_side < 0, -1.0, 1.0).to(points.dtype)
    vertex_distance = vertex_sign.detach() * safe_norm(from_vertex)
    distance = torch.where(interior, perpendicular, vertex_distance)
    distance = torch.where(valid, distance, 0.0)
    return EdgeDistance(distance, valid, index)


def hinge_sums(
    points: Tensor,
    point_mask: Tensor,
    start: Tensor,
    end: Tensor,
    start_normal: Tensor,
    end_normal: Tensor,
    edge_mask: Tensor,
    *,
    margin: float,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor]:
    """``sum over t of max(phi(p_t) + margin, 0)`` per trajectory, differentiable in the points.

    ``phi`` is the signed distance of :func:`signed_distance_to_edges`. On the numba and triton
    backends the search, signed distance, hinge and sum run in one kernel that returns the
    gradient too; on the torch backend the per-point distances are summed.

    Args:
        points: ``(B, G, T, 2)`` ``G`` trajectories of ``T`` points per scene.
        point_mask: ``(B, G, T)`` validity of the points; masked points add 0.
        start: ``(B, E, 2)`` edge starts.
        end: ``(B, E, 2)`` edge ends.
        start_normal: ``(B, E, 2)`` pseudo-normals at the starts.
        end_normal: ``(B, E, 2)`` pseudo-normals at the ends.
        edge_mask: ``(B, E)`` validity of the edges.
        margin: metres added to the signed distance before the hinge, >= 0.
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"triton"``.

    Returns:
        ``sums`` ``(B, G)`` (dtype of ``points``; 0 where not valid) and ``valid`` ``(B, G)``:
        some point of the trajectory has a distance (a valid point in a scene with edges).
    """
    edges = (start, end, start_normal, end_normal, edge_mask)
    chosen = resolve_backend(backend, points.device)
    if chosen == "torch":
        B, G, T, _ = points.shape
        per_point = signed_distance_to_edges(
            points.reshape(B, G * T, 2), point_mask.reshape(B, G * T), *edges, backend="torch"
        )
        distance = per_point.distance.reshape(B, G, T)
        found = per_point.valid.reshape(B, G, T)
        penalty = torch.where(found, torch.relu(distance + margin), 0.0)
        return penalty.sum(-1), found.any(-1)
    if chosen == "triton":
        from ontrack.geometry._triton_kernels import triton_hinge_sums as kernel
    else:
        kernel = numba_hinge_sums
    sums, valid = with_precomputed_gradient(kernel, points, point_mask, margin, *edges)
    return sums, valid
