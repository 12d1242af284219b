"""ontrack: keep vehicle trajectory predictions on the road.

Differentiable offroad, direction-consistency and mode-diversity losses for every predicted mode,
the same quantities as metrics, and the map tensors and geometry they need.
"""

from ontrack.maps import (
    Centerlines,
    DrivableArea,
    RoadEdges,
    contains,
    nearest_centerline_point,
    signed_distance,
)

__version__ = "0.1.0"

__all__ = [
    "Centerlines",
    "DrivableArea",
    "RoadEdges",
    "__version__",
    "contains",
    "nearest_centerline_point",
    "signed_distance",
]
