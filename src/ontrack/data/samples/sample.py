"""The per-sample type :class:`AgentSample` and the keys that name samples and their recordings."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from ontrack.data import schema
from ontrack.data.scene import BoolArray, Float32Array, FloatArray, IntArray, Scene


@dataclass(frozen=True)
class AgentSample:
    """One agent-centric sample, numpy only (the per-sample twin of :class:`AgentBatch`).

    All coordinates are in the agent frame (origin at the target's current position, +x along
    its current heading), metres; headings in radians wrapped to (-pi, pi]. Padded entries are
    zero and masked.

    Attributes:
        agent_position: ``(N, H, 2)`` float32 histories; agent 0 is the target, the last step
            is the current one.
        agent_heading: ``(N, H)`` float32.
        agent_velocity: ``(N, H, 2)`` float32, m/s.
        agent_size: ``(N, 2)`` float32 length and width at the current step.
        agent_type: ``(N,)`` int64 ids into :data:`~ontrack.data.scene.OBJECT_TYPES`.
        agent_valid: ``(N, H)`` bool.
        polyline_position: ``(L, S, 2)`` float32 map polyline pieces.
        polyline_direction: ``(L, S, 2)`` float32 unit directions.
        polyline_type: ``(L,)`` int64 ids into :data:`~ontrack.data.batch.POLYLINE_TYPES`.
        polyline_valid: ``(L, S)`` bool.
        future: ``(T, 2)`` float32 ground-truth future of the target.
        future_valid: ``(T,)`` bool.
        area_edges: ``(E, 4, 2)`` float32 edges of the map boundary (drivable area or road
            edges, see ``extras["map_kind"]``) cropped to ``map_radius`` (rows start, end,
            start pseudo-normal, end pseudo-normal; see
            :meth:`~ontrack.maps.boundary.OrientedBoundary.edge_arrays`).
        centerline_points: ``(C, 2)`` float32 centreline points within ``map_radius``.
        centerline_yaw: ``(C,)`` float32 traffic direction.
        centerline_polyline: ``(C,)`` int64 polyline index (contiguous runs, from 0).
        origin: ``(2,)`` float64 world position of the agent frame's origin.
        yaw: float64 world heading of the agent frame's +x axis.
        scenario_id: the scene's identifier.
        track_id: the target's track identifier.
        extras: JSON-able metadata (numpy arrays allowed): always ``sample_id``,
            ``timestamp``, ``source``, ``map_name``, ``split_key``, ``current_index``,
            ``target_index``, ``map_kind`` (a :class:`~ontrack.data.scene.MapKind` value),
            ``history_steps_available`` and ``map_coverage`` (bool, the rule of
            :data:`~ontrack.data.batch.MAP_COVERAGE_DISTANCE`: False gives the target no map
            term); synthetic scenes add
            ``maneuver_names``, ``maneuver_endpoints`` (``(K, 2)`` agent frame) and
            ``chosen_maneuver``.
    """

    agent_position: Float32Array
    agent_heading: Float32Array
    agent_velocity: Float32Array
    agent_size: Float32Array
    agent_type: IntArray
    agent_valid: BoolArray
    polyline_position: Float32Array
    polyline_direction: Float32Array
    polyline_type: IntArray
    polyline_valid: BoolArray
    future: Float32Array
    future_valid: BoolArray
    area_edges: Float32Array
    centerline_points: Float32Array
    centerline_yaw: Float32Array
    centerline_polyline: IntArray
    origin: FloatArray
    yaw: float
    scenario_id: str
    track_id: str
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def sample_id(self) -> str:
        """Key unique within a source: ``"{scenario_id}/{track_id}@{current_index}"``."""
        return str(self.extras["sample_id"])

    @property
    def timestamp(self) -> float:
        """Seconds of the current step from the start of its scene."""
        return float(self.extras["timestamp"])


def make_sample_id(scenario_id: str, track_id: str, current_index: int) -> str:
    """The key of one (window, target) sample, stable across runs and machines.

    Sliding windows of one log differ in ``current_index`` (the step on the scene's
    ``sample_rate_hz`` grid), so they never collide; two targets of one window differ in
    ``track_id``.
    """
    return f"{scenario_id}/{track_id}@{current_index}"


#: Fields of :class:`AgentSample` that are arrays (from :data:`ontrack.data.schema.FIELDS`).
ARRAY_FIELDS = schema.array_field_names()


_NUSCENES_SCENE = re.compile(r"^(scene-\d+)")


def split_key(scene_or_id: Scene | str, source: str | None = None) -> str:
    """The unit that must never be split between train and validation.

    nuScenes samples named ``scene-XXXX_<instance>_<sample>`` all come from the recorded scene
    ``scene-XXXX`` (as do the whole scenes of the same name), so their key is
    ``"nuscenes/scene-XXXX"``; every other scene is its own unit (``"<source>/<scenario_id>"``:
    an Argoverse 2 log id, a scenario id, a synthetic seed).

    Args:
        scene_or_id: a scene, or a scenario id (then ``source`` is required).
        source: the scene's source when an id is given.
    """
    if isinstance(scene_or_id, Scene):
        sid, src = scene_or_id.scenario_id, scene_or_id.source
    else:
        if source is None:
            raise ValueError("source: required when a scenario id is given")
        sid, src = scene_or_id, source
    if src == "nuscenes":
        m = _NUSCENES_SCENE.match(sid)
        if m:
            return f"nuscenes/{m.group(1)}"
    return f"{src}/{sid}"
