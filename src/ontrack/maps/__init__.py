"""Map tensors: padded, masked, batched drivable areas, road edges and centrelines."""

from ontrack.maps.boundary import DrivableArea, OrientedBoundary, RoadEdges, agent_frame_transform
from ontrack.maps.centerlines import Centerlines, wrap_angle
from ontrack.maps.queries import (
    NearestCenterline,
    contains,
    nearest_centerline_point,
    signed_distance,
)

__all__ = [
    "Centerlines",
    "DrivableArea",
    "NearestCenterline",
    "OrientedBoundary",
    "RoadEdges",
    "agent_frame_transform",
    "contains",
    "nearest_centerline_point",
    "signed_distance",
    "wrap_angle",
]
