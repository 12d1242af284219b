"""Map tensors: padded, masked, batched drivable areas, road edges and centrelines."""

from ontrack.geometry.frames import agent_frame_transform, wrap_angle
from ontrack.maps.boundary import DrivableArea, OrientedBoundary, RoadEdges
from ontrack.maps.centerlines import Centerlines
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
