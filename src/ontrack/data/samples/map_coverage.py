"""Whether the map terms apply to a sample's target: the map-coverage rule.

See :data:`~ontrack.data.batch.MAP_COVERAGE_DISTANCE` for the rule and why its distance.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ontrack.data.batch import MAP_COVERAGE_DISTANCE
from ontrack.data.samples import _crop_kernels
from ontrack.data.samples.chunk_boxes import REACH_MARGIN
from ontrack.data.scene import Float32Array, FloatArray, IntArray
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.queries import signed_distance

__all__ = ["has_map_coverage"]


def _distance_to_segments(start: FloatArray, end: FloatArray) -> float:
    """Distance from the agent-frame origin to the nearest of the segments (inf for none)."""
    if len(start) == 0:
        return math.inf
    a = np.asarray(start, dtype=np.float64)
    ab = np.asarray(end, dtype=np.float64) - a
    length_sq = (ab * ab).sum(1)
    t = np.clip(-(a * ab).sum(1) / np.where(length_sq > 0, length_sq, 1.0), 0.0, 1.0)
    return float(np.hypot(*(a + t[:, None] * ab).T).min())


def has_map_coverage(
    area_edges: Float32Array,
    centerline_points: Float32Array,
    centerline_polyline: IntArray,
    distance: float = MAP_COVERAGE_DISTANCE,
) -> bool:
    """The map-coverage rule of :data:`~ontrack.data.batch.MAP_COVERAGE_DISTANCE` for a sample.

    Args:
        area_edges: ``(E, 4, 2)`` the sample's map boundary edges (agent frame).
        centerline_points: ``(C, 2)`` its centreline points (agent frame).
        centerline_polyline: ``(C,)`` their run ids (consecutive points of one run are joined
            by a segment; a lone point counts as a point).
        distance: the coverage distance, metres.

    Returns:
        True when some centreline comes within ``distance`` of the target's current position
        (the origin) and the position is inside the map boundary or outside it by at most
        ``distance``. A sample with no centreline or no boundary edge has no coverage.
    """
    points = np.asarray(centerline_points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0 or len(area_edges) == 0:
        return False
    # Only the comparisons with `distance` matter, so features whose box lies farther than
    # that (plus a margin over rounding) are left out of the minima.
    reach = distance + REACH_MARGIN
    # the lane segments (consecutive points of one run) whose box meets the square, in order
    joined = np.asarray(centerline_polyline)[1:] == np.asarray(centerline_polyline)[:-1]
    near_lane = _crop_kernels.boxes_meet_square(points[:-1], points[1:], reach)
    near_lane = near_lane[joined[near_lane]]
    near_point = _crop_kernels.boxes_meet_square(points, points, reach)
    to_lane = min(
        float(np.hypot(points[near_point, 0], points[near_point, 1]).min(initial=math.inf)),
        _distance_to_segments(points[:-1][near_lane], points[1:][near_lane]),
    )
    if to_lane > distance:
        return False
    edges = np.asarray(area_edges, dtype=np.float64)
    near_edge = _crop_kernels.boxes_meet_square(edges[:, 0], edges[:, 1], reach)
    if _distance_to_segments(edges[near_edge, 0], edges[near_edge, 1]) <= distance:
        return True
    # farther than `distance` from every edge: covered only from inside (the sign of the
    # signed distance, which follows the nearest edge's pseudo-normals)
    boundary = OrientedBoundary.from_edge_arrays([edges], dtype=torch.float64)
    inside = signed_distance(torch.zeros(1, 1, 2, dtype=torch.float64), boundary)
    return bool(inside.item() < 0)
