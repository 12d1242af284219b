"""Agent-centric samples cut from scenes, and their collation into an :class:`AgentBatch`.

A *sample* is one (window, target) pair of a :class:`~ontrack.data.scene.Scene`: the target's
history and ground-truth future, its nearest neighbours' histories, vectorised map polylines for
model input, and the drivable area and centrelines the losses need, all in the **agent frame**
(origin at the target's current position, +x along its current heading; metres, radians). The
world pose of that frame (``origin``, ``yaw``, float64) is kept, so that
``to_world(points, origin, yaw)`` maps predictions back to world coordinates exactly and
:func:`to_agent` inverts it.

Windows and targets (:attr:`SampleConfig.target_selection`):

- ``"dataset"``: the scene's own ``current_index`` and ``target_indices`` (nuScenes
  ``tracks_to_predict``, Argoverse 2 focal and scored tracks, the synthetic target). Partial
  futures are kept with their validity mask; a target without any valid future step is skipped.
- ``"moving_vehicles"``: every ``VEHICLE`` track valid at the current step whose window is fully
  observed (every future step, and every history step when ``require_full_history``) and that
  moves more than ``min_future_displacement`` metres from its current position during the future.
  Scenes with a ``current_index`` give that one window; whole logs (``current_index is None``)
  give sliding windows every ``window_stride`` steps.
- ``"auto"`` (default): ``"dataset"`` where the scene has a current index and targets, else
  ``"moving_vehicles"``.

Nothing is dropped silently: :func:`extract_samples` returns, next to the samples, a counter of
every candidate that did not become a sample, by reason (see :class:`SkipReason`).

Map coverage: a sample whose target has no centreline, or no map boundary, near its current
position (:data:`MAP_COVERAGE_DISTANCE`, e.g. Argoverse 2 sensor-log windows outside the log's
lane map) is kept, with ``extras["map_coverage"] = False``: its map metrics are undefined and it
adds no auxiliary map loss, like a non-vehicle target; sources count it under
:data:`NO_MAP_COVERAGE`.

Scenes recorded at another rate than :attr:`SampleConfig.sample_rate_hz` are resampled first
(:func:`resample_scene`, linear in position, velocity and size, shorter-arc in heading).

Map kinds (:class:`MapKind`): the losses and metrics see one
:class:`~ontrack.maps.boundary.OrientedBoundary` per sample, ``area_edges``: the drivable area
(even-odd fill of the scene's rings) when the scene has rings, else its oriented road edges
(Waymo), so that when a source has both the drivable area is used. The kind is recorded in
``extras["map_kind"]`` and :func:`collate_samples` batches it as a
:class:`~ontrack.maps.boundary.DrivableArea`, a :class:`~ontrack.maps.boundary.RoadEdges` or,
for a batch mixing kinds, their common base.

Short histories: a window whose history starts before the scene's first step (Waymo: 11 steps
recorded, 21 asked for) is padded and masked, never skipped; ``extras["history_steps_available"]``
says how many steps of the window lie inside the recording.

Map polylines (model input): lanes, intersection connectors, road lines, road edges (the
drivable-area rings when the source has no road edges), crosswalks and the scene's
``other_polylines`` (bike lanes, driveways, stop signs: type ``OTHER``; a single-point feature
is one point with a zero direction) are resampled every
``polyline_spacing`` metres once per scene in the world frame; per sample the points inside a
square window of half-size ``polyline_window_half_size`` centred ``polyline_window_ahead``
metres ahead of the target are kept, split into contiguous pieces of ``polyline_points`` points,
and the ``max_polylines`` pieces nearest to the target are kept, nearest first.

Modules: :mod:`~ontrack.data.samples.config` (settings, map kinds, skip reasons),
:mod:`~ontrack.data.samples.sample` (:class:`AgentSample` and its keys),
:mod:`~ontrack.data.samples.resample` (time grids), the map per scene
(:mod:`~ontrack.data.samples.map_context`, :mod:`~ontrack.data.samples.polyline_resampling`,
:mod:`~ontrack.data.samples.chunk_boxes`) and per sample (:mod:`~ontrack.data.samples.map_crop`,
:mod:`~ontrack.data.samples.map_coverage`), :mod:`~ontrack.data.samples.extract` (windows,
targets, building samples) and :mod:`~ontrack.data.samples.collate` (batching).
"""

from __future__ import annotations

from ontrack.data.batch import MAP_COVERAGE_DISTANCE, NO_MAP_COVERAGE
from ontrack.data.samples.collate import collate_samples
from ontrack.data.samples.config import (
    MAP_KINDS,
    SKIP_REASONS,
    MapKind,
    SampleConfig,
    SkipReason,
)
from ontrack.data.samples.extract import extract_samples
from ontrack.data.samples.map_context import SceneContext
from ontrack.data.samples.resample import ON_GRID_TOLERANCE, resample_scene
from ontrack.data.samples.sample import ARRAY_FIELDS, AgentSample, make_sample_id, split_key

# to_world / to_agent live in ontrack.geometry.frames; re-exported here (public API).
from ontrack.geometry.frames import to_agent, to_world

__all__ = [
    "ARRAY_FIELDS",
    "MAP_COVERAGE_DISTANCE",
    "MAP_KINDS",
    "NO_MAP_COVERAGE",
    "ON_GRID_TOLERANCE",
    "SKIP_REASONS",
    "AgentSample",
    "MapKind",
    "SampleConfig",
    "SceneContext",
    "SkipReason",
    "collate_samples",
    "extract_samples",
    "make_sample_id",
    "resample_scene",
    "split_key",
    "to_agent",
    "to_world",
]
