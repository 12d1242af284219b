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
    from ontrack._validation import checks_enabled, set_checks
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
    "checks_enabled",
    "contains",
    "nearest_centerline_point",
    "set_checks",
    "signed_distance",
]

_LAZY = {name: "ontrack.maps" for name in __all__ if name != "__version__"}
_LAZY.update(set_checks="ontrack._validation", checks_enabled="ontrack._validation")
__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)
