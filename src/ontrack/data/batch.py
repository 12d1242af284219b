"""The batch contract between the data layer and the models / training.

An :class:`AgentBatch` holds ``B`` agent-centric samples: origin at the target agent's current
position, +x along its current heading (metres, radians, 10 Hz by default). Agent index 0 is
always the target. Everything is padded with explicit masks; padded entries hold zeros, never
sentinel coordinates. Models build their own input features from these raw fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Self

import torch
from torch import Tensor

from ontrack.data import schema
from ontrack.data.scene import OBJECT_TYPES, MapKind, ObjectType
from ontrack.geometry.frames import to_world
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines

#: Target types the map-compliance terms describe (offroad, direction consistency, the
#: feasibility-gated diversity, their rates): vehicles keep to the drivable area and follow
#: the lanes' direction; pedestrians and cyclists leave both legitimately (pavements,
#: crossings). Other targets (Waymo's ``tracks_to_predict`` holds them) get no map term.
MAP_TARGET_TYPES = (ObjectType.VEHICLE,)

#: Map coverage rule, metres: a target has map coverage when, at its current position, some
#: centreline (segment between consecutive points) lies within this distance *and* the map
#: boundary (drivable area or road edges) does: inside it, or outside by at most this much.
#: A target without coverage gets no map term, exactly like a non-vehicle target (its sample
#: carries ``extras["map_coverage"] = False``, see :attr:`AgentBatch.map_target`, and is
#: counted under :data:`NO_MAP_COVERAGE`). Why 20 m: on the shared samples every target that
#: drives on a mapped road is within 6.5 m of a centreline (nuScenes 0.9 m, Argoverse 2 6.0 m,
#: Waymo 6.5 m) and at most 3.1 m outside the boundary, while the 5 of 349 Argoverse 2
#: sensor-log windows outside the log's lane map are 74-86 m from every centreline (though
#: next to or on a patch of drivable area, so "no lane *and* no area" would keep them); 20 m
#: (five lane widths) separates the two with room on both sides. Both parts are required
#: because each map metric reads one of them: direction consistency the centrelines, offroad
#: (and the feasibility gate of diversity) the boundary.
MAP_COVERAGE_DISTANCE = 20.0

#: The ``map_undefined`` count reason of samples without map coverage.
NO_MAP_COVERAGE = "no_map_coverage"

#: Map polyline type ids used in ``polyline_type``.
POLYLINE_TYPES = ("LANE", "LANE_CONNECTOR", "ROAD_LINE", "ROAD_EDGE", "CROSSWALK", "OTHER")


# origin and yaw: float64 whatever the batch's dtype (see AgentBatch.to)
_POSE_FIELDS = frozenset(f.name for f in schema.fields_of_kind("pose"))


@dataclass(frozen=True)
class AgentBatch:
    """A padded batch of agent-centric samples.

    Attributes:
        agent_position: ``(B, N, H, 2)`` history positions of the target (index 0) and its
            ``N - 1`` nearest agents; the last history step is the current one.
        agent_heading: ``(B, N, H)`` headings.
        agent_velocity: ``(B, N, H, 2)`` velocities, m/s.
        agent_size: ``(B, N, 2)`` box length and width, metres.
        agent_type: ``(B, N)`` int64 ids into :data:`~ontrack.data.scene.OBJECT_TYPES`.
        agent_valid: ``(B, N, H)`` bool.
        polyline_position: ``(B, L, S, 2)`` map polylines (lanes, road lines, edges, crosswalks)
            resampled and split into pieces of ``S`` points, nearest ``L`` kept.
        polyline_direction: ``(B, L, S, 2)`` unit direction of each polyline point.
        polyline_type: ``(B, L)`` int64 ids into :data:`POLYLINE_TYPES`.
        polyline_valid: ``(B, L, S)`` bool.
        future: ``(B, T, 2)`` ground-truth future of the target.
        future_valid: ``(B, T)`` bool.
        area: map boundary of each sample (agent frame, cropped): a
            :class:`~ontrack.maps.boundary.DrivableArea`, :class:`~ontrack.maps.boundary.RoadEdges`
            or, for a batch mixing the two, their base class; see :attr:`map_kind`.
        centerlines: centrelines with headings, connectors included (agent frame, cropped).
        origin: ``(B, 2)`` world position of the agent frame's origin.
        yaw: ``(B,)`` world heading of the agent frame's +x axis.
        scenario_id: ``B`` scenario identifiers.
        track_id: ``B`` target track identifiers.
        extras: free per-sample metadata (e.g. synthetic manoeuvre endpoints in the agent frame).
    """

    agent_position: Tensor
    agent_heading: Tensor
    agent_velocity: Tensor
    agent_size: Tensor
    agent_type: Tensor
    agent_valid: Tensor
    polyline_position: Tensor
    polyline_direction: Tensor
    polyline_type: Tensor
    polyline_valid: Tensor
    future: Tensor
    future_valid: Tensor
    area: OrientedBoundary
    centerlines: Centerlines
    origin: Tensor
    yaw: Tensor
    scenario_id: tuple[str, ...]
    track_id: tuple[str, ...]
    extras: tuple[dict[str, Any], ...] = field(default_factory=tuple)

    @property
    def batch_size(self) -> int:
        """Number of samples ``B``."""
        return int(self.future.shape[0])

    @property
    def map_kind(self) -> tuple[str, ...]:
        """``B`` map kinds (:class:`~ontrack.data.scene.MapKind` values) of the samples."""
        return tuple(str(e.get("map_kind", MapKind.DRIVABLE_AREA)) for e in self.extras)

    @property
    def map_target(self) -> Tensor:
        """``(B,)`` bool: map terms apply to the sample's target.

        True for a target of a :data:`MAP_TARGET_TYPES` type with map coverage
        (``extras["map_coverage"]``, see :data:`MAP_COVERAGE_DISTANCE`; a sample without the
        key, e.g. of a batch built by hand, counts as covered).
        """
        ids = [OBJECT_TYPES.index(t) for t in MAP_TARGET_TYPES]
        device = self.agent_type.device
        typed = torch.isin(self.agent_type[:, 0], torch.tensor(ids, device=device))
        if len(self.extras) != self.batch_size:
            return typed
        covered = [bool(e.get("map_coverage", True)) for e in self.extras]
        return typed & torch.tensor(covered, dtype=torch.bool, device=device)

    def map_target_mask(self) -> Tensor | None:
        """:attr:`map_target`, or None when it holds for every sample.

        The one mask of the map terms: evaluation leaves the map metrics of the other samples
        undefined (NaN, out of means and counts) and training gives them no auxiliary term.

        The ``map_valid`` / ``valid`` argument of the metrics and losses: None keeps their
        unmasked path (and its results bit for bit) for batches of vehicles only.
        """
        mask = self.map_target
        return None if bool(mask.all()) else mask

    @property
    def sample_id(self) -> tuple[str, ...]:
        """``B`` sample keys (see :func:`ontrack.data.samples.make_sample_id`)."""
        return tuple(str(e["sample_id"]) for e in self.extras)

    @property
    def start(self) -> Tensor:
        """``(B, 2)`` current position of the target in the agent frame (the origin)."""
        return self.agent_position[:, 0, -1]

    def to_world(self, points: Tensor) -> Tensor:
        """Map agent-frame points ``(B, ..., 2)`` to world coordinates, in float64.

        ``points`` are e.g. predictions ``(B, M, T, 2)``; see
        :func:`ontrack.geometry.frames.to_world`.
        """
        o = self.origin.to(device=points.device, dtype=torch.float64)
        y = self.yaw.to(device=points.device, dtype=torch.float64)
        return to_world(points.to(torch.float64), o, y)

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Self:
        """Move every tensor (floating ones also to ``dtype``) and the maps.

        ``origin`` and ``yaw`` keep their dtype (float64 from
        :func:`~ontrack.data.samples.collate_samples`): they locate the agent frame in city
        coordinates, where float32 would lose millimetres to centimetres.
        """
        changes: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Tensor):
                keep = f.name in _POSE_FIELDS
                cast = dtype if value.is_floating_point() and not keep else None
                changes[f.name] = value.to(device=device, dtype=cast)
            elif isinstance(value, OrientedBoundary | Centerlines):
                changes[f.name] = value.to(device=device, dtype=dtype)
        return replace(self, **changes)
