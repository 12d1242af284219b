"""Public map queries: signed distance, containment and nearest centreline point."""

from __future__ import annotations

from typing import Literal, NamedTuple, overload

import torch
from torch import Tensor

from ontrack._validation import check_mask, check_same_batch, check_tensor, to_map_dtype
from ontrack.geometry import (
    gather_elements,
    nearest_elements,
    safe_norm,
    signed_distance_to_edges,
)
from ontrack.geometry.frames import wrap_angle
from ontrack.geometry.segments import projection_parameter
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines


def _flatten_points(
    points: Tensor, mask: Tensor | None, batch: int, what: str
) -> tuple[Tensor, Tensor, tuple[int, ...]]:
    check_tensor("points", points, min_dim=2, last_dim=2)
    check_same_batch("points", points, batch, what)
    shape = tuple(points.shape[:-1])
    valid = check_mask("mask", mask, shape, points.device)
    return points.reshape(batch, -1, 2), valid.reshape(batch, -1), shape


@overload
def signed_distance(
    points: Tensor,
    boundary: OrientedBoundary,
    *,
    mask: Tensor | None = ...,
    return_valid: Literal[False] = ...,
) -> Tensor: ...


@overload
def signed_distance(
    points: Tensor,
    boundary: OrientedBoundary,
    *,
    mask: Tensor | None = ...,
    return_valid: Literal[True],
) -> tuple[Tensor, Tensor]: ...


def signed_distance(
    points: Tensor,
    boundary: OrientedBoundary,
    *,
    mask: Tensor | None = None,
    return_valid: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Exact signed distance from points to a drivable area or to road edges.

    Args:
        points: ``(B, ..., 2)`` query points in the map's frame (metres), any dtype the map has.
        boundary: a :class:`~ontrack.DrivableArea` or :class:`~ontrack.RoadEdges` of ``B``
            scenes.
        mask: optional ``(B, ...)`` validity of the points.
        return_valid: also return the validity mask.

    Returns:
        ``(B, ...)`` signed distance: negative inside the drivable area (left of road edges),
        positive outside, magnitude = distance to the nearest boundary edge. Scenes without
        edges and masked points give 0 with validity False. Differentiable w.r.t. ``points``
        (see :func:`ontrack.geometry.signed_distance_to_edges` for behaviour on
        edges, vertices and zero-length edges). With ``return_valid`` a ``(distance, valid)``
        pair.

    Raises:
        ValueError: for a wrong shape, a non-floating dtype, NaN coordinates, a batch size that
            differs from the map's or a dtype that differs from the map's.
    """
    flat, valid, shape = _flatten_points(points, mask, boundary.batch_size, "the map")
    flat = to_map_dtype("points", flat, boundary.dtype, "the map")
    result = signed_distance_to_edges(
        flat,
        valid,
        boundary.start,
        boundary.end,
        boundary.start_normal,
        boundary.end_normal,
        boundary.mask,
    )
    distance = result.distance.reshape(shape)
    if return_valid:
        return distance, result.valid.reshape(shape)
    return distance


def contains(points: Tensor, boundary: OrientedBoundary, *, mask: Tensor | None = None) -> Tensor:
    """Whether points lie strictly inside the drivable area (``(B, ...)`` bool, no gradient)."""
    with torch.no_grad():
        distance, valid = signed_distance(points, boundary, mask=mask, return_valid=True)
    return valid & (distance < 0)


class NearestCenterline(NamedTuple):
    """Result of :func:`nearest_centerline_point`.

    Attributes:
        distance: ``(B, ...)`` Euclidean distance to the nearest point of any centreline
            polyline, metres (differentiable w.r.t. the query points).
        point: ``(B, ..., 2)`` that nearest point (on a segment between centreline points).
        yaw: ``(B, ...)`` traffic direction there: the two end yaws interpolated along the
            shorter arc.
        point_index: ``(B, ...)`` index of the centreline point that starts the nearest segment.
        valid: ``(B, ...)`` False for masked points and scenes without centrelines.
    """

    distance: Tensor
    point: Tensor
    yaw: Tensor
    point_index: Tensor
    valid: Tensor


def nearest_centerline_point(
    points: Tensor, centerlines: Centerlines, *, mask: Tensor | None = None
) -> NearestCenterline:
    """Nearest point on the centreline polylines, with its heading.

    Args:
        points: ``(B, ..., 2)`` query points.
        centerlines: centrelines of ``B`` scenes; consecutive points of one polyline are joined
            by straight segments, a single-point polyline is a point.
        mask: optional ``(B, ...)`` validity of the points.

    Returns:
        :class:`NearestCenterline`; invalid entries hold 0.
    """
    flat, valid, shape = _flatten_points(points, mask, centerlines.batch_size, "the centrelines")
    start, end, has_next = centerlines.segments()
    index, found = nearest_elements(flat, valid, start, end, centerlines.mask)
    a = gather_elements(start, index)
    b = gather_elements(end, index)
    with torch.no_grad():
        t = projection_parameter(flat - a, torch.zeros_like(a), b - a)
    nearest = a + t.unsqueeze(-1) * (b - a)
    distance = torch.where(found, safe_norm(flat - nearest), 0.0)
    yaw_a = gather_elements(centerlines.yaw, index)
    nxt = torch.where(gather_elements(has_next, index), index + 1, index).clamp_max(
        max(centerlines.yaw.shape[1] - 1, 0)
    )
    yaw_b = gather_elements(centerlines.yaw, nxt)
    yaw = wrap_angle(yaw_a + t * wrap_angle(yaw_b - yaw_a))
    return NearestCenterline(
        distance=distance.reshape(shape),
        point=torch.where(found.unsqueeze(-1), nearest, 0.0).reshape(*shape, 2),
        yaw=torch.where(found, yaw, 0.0).reshape(shape),
        point_index=index.reshape(shape),
        valid=found.reshape(shape),
    )
