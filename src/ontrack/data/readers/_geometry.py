"""The readers' geometry helpers, one module per concept, under the names they have always had.

- :mod:`~ontrack.data.readers._polylines`: repeated points, headings, resampling, lane
  centrelines from boundaries;
- :mod:`~ontrack.data.readers._rings`: drivable-area rings (validation, geometries, unions);
- :mod:`~ontrack.data.readers._road_edges`: road-edge polylines (joining, orientation).

Conventions (the README's "Conventions"; :class:`~ontrack.data.scene.MapData`): metres, yaw =
``atan2(dy, dx)`` wrapped to (-pi, pi]; rings are stored *open* (no repeated closing point) and
their even-odd fill is the drivable area.
"""

from __future__ import annotations

from ontrack.data.readers._polylines import (
    centerline_with_yaw,
    drop_repeated_points,
    midpoint_centerline,
    polyline_yaw,
    resample_polyline,
)
from ontrack.data.readers._rings import (
    RING_PROBLEMS,
    open_ring,
    polygons_to_rings,
    ring_problem,
    rings_from_geometry,
    usable_rings,
)
from ontrack.data.readers._road_edges import (
    EdgeOrientation,
    join_polyline_chains,
    orient_road_edges,
)
from ontrack.geometry.frames import wrap_angle

__all__ = [
    "RING_PROBLEMS",
    "EdgeOrientation",
    "centerline_with_yaw",
    "drop_repeated_points",
    "join_polyline_chains",
    "midpoint_centerline",
    "open_ring",
    "orient_road_edges",
    "polygons_to_rings",
    "polyline_yaw",
    "resample_polyline",
    "ring_problem",
    "rings_from_geometry",
    "usable_rings",
    "wrap_angle",
]
