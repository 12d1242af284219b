"""The common in-memory scene type every reader produces.

A :class:`Scene` is plain numpy: world (city / map) coordinates in metres, headings in radians
(``atan2(dy, dx)``, counter-clockwise from +x), a uniform time grid. Readers convert their source
into this type; sample extraction (agent-centric windows) and map tensors are built from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]
Float32Array = NDArray[np.float32]


class ObjectType(StrEnum):
    """The object types every reader maps its own categories onto.

    A member is its string value (``ObjectType.VEHICLE == "VEHICLE"``), which is what files and
    reports hold.
    """

    VEHICLE = "VEHICLE"
    PEDESTRIAN = "PEDESTRIAN"
    CYCLIST = "CYCLIST"
    OTHER = "OTHER"


#: The :class:`ObjectType` values in id order: samples' ``agent_type`` ids index this tuple.
OBJECT_TYPES: tuple[str, ...] = tuple(t.value for t in ObjectType)


class MapKind(StrEnum):
    """What a sample's map boundary (``area_edges``, ``extras["map_kind"]``) is made of.

    The drivable area (the even-odd fill of the scene's rings, used whenever a scene has
    rings), the scene's oriented road edges, or nothing (only with
    ``SampleConfig.require_drivable_area=False``). A member is its string value.
    """

    DRIVABLE_AREA = "drivable_area"
    ROAD_EDGES = "road_edges"
    NONE = "none"


#: The :class:`MapKind` values.
MAP_KINDS: tuple[str, ...] = tuple(k.value for k in MapKind)


#: ``Scene.attributes`` key of the ids a scene's samples take instead of :func:`make_sample_id`'s:
#: target track index -> sample id, for the sample at the scene's ``current_index`` (the
#: scenes ``ontrack attack export`` writes carry them, so that a sample read back keeps its
#: export id).
SAMPLE_IDS_ATTRIBUTE = "sample_ids"


@dataclass(frozen=True)
class Tracks:
    """Agent states on the scene's time grid.

    Attributes:
        ids: ``A`` track identifiers.
        object_type: ``(A,)`` :class:`ObjectType` members (or their string values).
        position: ``(A, T, 2)`` world positions in metres.
        heading: ``(A, T)`` yaw in radians, wrapped to (-pi, pi].
        velocity: ``(A, T, 2)`` world velocity in m/s.
        size: ``(A, T, 2)`` box length and width in metres.
        valid: ``(A, T)`` True where the agent was observed; other entries are undefined.
    """

    ids: tuple[str, ...]
    object_type: tuple[str, ...]
    position: FloatArray
    heading: FloatArray
    velocity: FloatArray
    size: FloatArray
    valid: BoolArray

    @property
    def num_agents(self) -> int:
        """Number of tracks ``A``."""
        return len(self.ids)

    @property
    def num_steps(self) -> int:
        """Number of time steps ``T``."""
        return int(self.valid.shape[1])


@dataclass(frozen=True)
class MapData:
    """Static map of a scene in world coordinates.

    Attributes:
        drivable_rings: closed rings (``(N, 2)``, closing point optional) whose even-odd fill is the
            drivable area; overlapping source polygons are already unioned.
        centerlines: lane centrelines ``(N, 3)`` as (x, y, yaw), intersection connectors included.
        centerline_is_connector: ``(C,)`` True for lanes inside intersections.
        road_edges: oriented road-edge polylines ``(N, 2)``, road on the left.
        road_lines: painted lines / lane boundaries ``(N, 2)`` for model input.
        road_line_types: one type string per road line.
        crosswalks: crosswalk polygons ``(N, 2)``.
        other_polylines: further map features kept for model input only (never for losses):
            ``(N, 2)`` polylines (e.g. bike lanes), polygons whose last point repeats the
            first (e.g. driveways) and single points ``(1, 2)`` (e.g. stop signs).
        other_polyline_types: the source type of each of ``other_polylines`` (e.g.
            ``"LANE_BIKE_LANE"``, ``"DRIVEWAY"``, ``"STOP_SIGN"``).
    """

    drivable_rings: tuple[FloatArray, ...] = ()
    centerlines: tuple[FloatArray, ...] = ()
    centerline_is_connector: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    road_edges: tuple[FloatArray, ...] = ()
    road_lines: tuple[FloatArray, ...] = ()
    road_line_types: tuple[str, ...] = ()
    crosswalks: tuple[FloatArray, ...] = ()
    other_polylines: tuple[FloatArray, ...] = ()
    other_polyline_types: tuple[str, ...] = ()


@dataclass(frozen=True)
class Scene:
    """One recorded (or generated) scene.

    Attributes:
        scenario_id: identifier unique within its source.
        source: dataset name, e.g. ``"nuscenes"``, ``"av2"``, ``"synthetic"``.
        map_name: city or map name.
        timestamps: ``(T,)`` seconds on a uniform grid.
        tracks: the agents.
        map: the static map.
        target_indices: indices into the tracks of the agents to predict (may be empty).
        current_index: the "present" step for prediction samples, or None for whole logs.
        sdc_index: index of the recording vehicle, or None.
        attributes: source-specific extras (e.g. the synthetic generator's feasible manoeuvres).
    """

    scenario_id: str
    source: str
    map_name: str
    timestamps: FloatArray
    tracks: Tracks
    map: MapData
    target_indices: IntArray
    current_index: int | None = None
    sdc_index: int | None = None
    attributes: dict[str, Any] = field(default_factory=dict)

    @property
    def sample_rate_hz(self) -> float:
        """Sampling rate derived from the time grid."""
        if len(self.timestamps) < 2:
            return 10.0
        return float(1.0 / np.median(np.diff(self.timestamps)))
