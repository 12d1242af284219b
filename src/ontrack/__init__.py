"""ontrack: keep vehicle trajectory predictions on the road.

Differentiable offroad, direction-consistency and mode-diversity losses for every predicted mode,
the same quantities as metrics, and the map tensors and geometry they need.

The top-level names are loaded on first use (PEP 562), so that ``import ontrack`` (and the
``ontrack`` command's help) does not pay for importing torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ontrack._lazy import lazy_attributes

if TYPE_CHECKING:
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

__getattr__, __dir__ = lazy_attributes(
    __name__, {name: "ontrack.maps" for name in __all__ if name != "__version__"}
)
