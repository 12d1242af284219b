"""The map side of samples, per scene: world-frame map data built once, shared by its samples.

:class:`SceneContext` holds a scene's map boundary, centrelines and map polylines resampled
every ``polyline_spacing`` metres (world frame); :mod:`~ontrack.data.samples.map_crop` cuts one
sample's share of them into its agent frame and :mod:`~ontrack.data.samples.map_coverage`
decides whether map terms apply to the sample's target (see the package docs of
:mod:`ontrack.data.samples` for the window rules).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from ontrack.data.batch import POLYLINE_TYPES
from ontrack.data.samples.chunk_boxes import REACH_MARGIN, ChunkBoxes
from ontrack.data.samples.config import SampleConfig
from ontrack.data.samples.polyline_resampling import (
    Resampled,
    resample_polylines,
    resample_polylines_in_box,
)
from ontrack.data.scene import FloatArray, IntArray, MapData, MapKind, Scene
from ontrack.geometry.frames import wrap_angle
from ontrack.maps.boundary import DrivableArea, OrientedBoundary, RoadEdges
from ontrack.maps.centerlines import Centerlines

_LANE, _CONNECTOR, _ROAD_LINE, _ROAD_EDGE, _CROSSWALK, _OTHER = range(6)
assert POLYLINE_TYPES[_CROSSWALK] == "CROSSWALK"


def _rings_near(
    rings: Sequence[FloatArray], origins: FloatArray | None, radius: float
) -> Sequence[FloatArray]:
    """The rings (or polylines) whose bounding box meets the box around ``origins`` + ``radius``."""
    if origins is None or len(origins) == 0 or not rings:
        return rings
    lo = origins.min(0) - radius
    hi = origins.max(0) + radius
    arrays = [np.asarray(r)[:, :2] for r in rings]
    sizes = np.array([len(a) for a in arrays])
    if not sizes.all():  # (an empty ring has no box: as np.max, refuse it)
        raise ValueError("rings: an empty ring or polyline has no bounding box")
    # every ring's box at once (NaN coordinates give a NaN box, which meets nothing)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    stacked = np.concatenate(arrays)
    meets = np.all(np.maximum.reduceat(stacked, starts) >= lo, axis=1)
    meets &= np.all(np.minimum.reduceat(stacked, starts) <= hi, axis=1)
    return [r for r, m in zip(rings, meets.tolist(), strict=True) if m]


_AREA_CACHE: OrderedDict[tuple[MapKind, bytes], OrientedBoundary] = OrderedDict()
_AREA_CACHE_SIZE = 8


def _map_boundary(kind: MapKind, polylines: Sequence[FloatArray]) -> OrientedBoundary | None:
    """World map boundary of one kind, memoised; None without polylines.

    ``kind`` ``DRIVABLE_AREA``: ``polylines`` are rings (:meth:`DrivableArea.from_rings`);
    ``ROAD_EDGES``: oriented road-edge polylines (:meth:`RoadEdges.from_polylines`).

    Scenes of one recording often share their map (the nuScenes prediction samples of one scene
    carry the same 500 m of rings), so the last few results are kept, keyed by the kind and a
    digest of the coordinates.
    """
    if not polylines:
        return None
    h = hashlib.blake2b(digest_size=16)
    for r in polylines:
        a = np.ascontiguousarray(np.asarray(r, dtype=np.float64)[:, :2])
        h.update(np.int64(len(a)).tobytes())
        h.update(a.tobytes())
    key = (kind, h.digest())
    hit = _AREA_CACHE.get(key)
    if hit is not None:
        _AREA_CACHE.move_to_end(key)
        return hit
    boundary: OrientedBoundary
    if kind == MapKind.ROAD_EDGES:
        boundary = RoadEdges.from_polylines([list(polylines)], dtype=torch.float64)
    else:
        boundary = DrivableArea.from_rings([list(polylines)], dtype=torch.float64)
    _AREA_CACHE[key] = boundary
    while len(_AREA_CACHE) > _AREA_CACHE_SIZE:
        _AREA_CACHE.popitem(last=False)
    return boundary


def _polyline_box(
    origins: FloatArray | None, config: SampleConfig
) -> tuple[FloatArray, FloatArray] | None:
    """The box outside which no map point enters the polyline window of a sample at ``origins``.

    ``origins`` is ``(K, 2)``; None or empty gives no box (None). A window point lies within
    ``half * sqrt(2)`` of the window centre, which is ``ahead`` metres from the origin.
    """
    if origins is None or len(origins) == 0:
        return None
    reach = (
        config.polyline_window_ahead
        + math.sqrt(2.0) * config.polyline_window_half_size
        + REACH_MARGIN
    )
    return origins.min(0) - reach, origins.max(0) + reach


def scene_map_kind(scene: Scene) -> MapKind:
    """The :class:`~ontrack.data.scene.MapKind` of a scene's samples (rings first)."""
    if scene.map.drivable_rings:
        return MapKind.DRIVABLE_AREA
    if scene.map.road_edges:
        return MapKind.ROAD_EDGES
    return MapKind.NONE


@dataclass(frozen=True)
class SceneContext:
    """World-frame map data of one scene, built once and shared by all its samples.

    Attributes:
        area: the scene's map boundary (``B = 1``, float64, world frame): a
            :class:`DrivableArea` when the scene has rings, else its :class:`RoadEdges`, else
            None.
        map_kind: which (:class:`~ontrack.data.scene.MapKind`).
        centerline_xy: ``(P, 2)`` centreline points (world).
        centerline_yaw: ``(P,)`` traffic direction.
        centerline_id: ``(P,)`` index of the source centreline of each point.
        poly_xy: ``(Q, 2)`` resampled polyline points for model input (world).
        poly_dir: ``(Q, 2)`` unit direction at each point (world).
        poly_id: ``(Q,)`` polyline index of each point (unique across kinds).
        poly_type: ``(Q,)`` :data:`~ontrack.data.batch.POLYLINE_TYPES` id of each point.
        area_edges: ``(E, 4, 2)`` the boundary's edge arrays
            (:meth:`~ontrack.maps.boundary.OrientedBoundary.edge_arrays`, world frame), derived.
        edge_boxes: :class:`ChunkBoxes` of ``area_edges`` (start and end), derived.
        poly_boxes: :class:`ChunkBoxes` of ``poly_xy``, derived.
        centerline_boxes: :class:`ChunkBoxes` of ``centerline_xy``, derived.
    """

    area: OrientedBoundary | None
    map_kind: MapKind
    centerline_xy: FloatArray
    centerline_yaw: FloatArray
    centerline_id: IntArray
    poly_xy: FloatArray
    poly_dir: FloatArray
    poly_id: IntArray
    poly_type: IntArray
    area_edges: FloatArray = field(init=False, repr=False)
    edge_boxes: ChunkBoxes = field(init=False, repr=False)
    poly_boxes: ChunkBoxes = field(init=False, repr=False)
    centerline_boxes: ChunkBoxes = field(init=False, repr=False)

    def __post_init__(self) -> None:
        edges = self.area.edge_arrays(0) if self.area is not None else np.zeros((0, 4, 2))
        object.__setattr__(self, "area_edges", edges)
        object.__setattr__(self, "edge_boxes", ChunkBoxes.of_points(edges[:, 0], edges[:, 1]))
        object.__setattr__(self, "poly_boxes", ChunkBoxes.of_points(self.poly_xy))
        object.__setattr__(self, "centerline_boxes", ChunkBoxes.of_points(self.centerline_xy))

    @classmethod
    def build(
        cls, scene: Scene, config: SampleConfig, origins: FloatArray | None = None
    ) -> SceneContext:
        """Build the context of ``scene`` (map boundary, centrelines, resampled polylines).

        Args:
            scene: the scene.
            config: sample settings.
            origins: optional ``(K, 2)`` world positions of the samples that will use the
                context. Rings (or road edges) whose bounding box lies farther than
                ``config.map_radius`` from the box around them are then left out of the map
                boundary. This is exact for every sample: such a ring neither contains a kept
                ring nor any point of the neighbourhood (so orientations and parity there are
                unchanged), a road edge's pseudo-normals are its own, and all their edges would
                be cropped away anyway. Likewise map polylines whose box lies outside every
                sample's polyline window are not resampled: the pieces of a window are cut
                where the polyline changes, so the others' pieces are the same. And of the
                resampled points only those inside that box are computed and kept (a point
                outside lies in no sample's window), each run of kept points of a polyline
                under an id of its own, so that the pieces are still cut where points were
                left out.
        """
        m = scene.map
        kind = scene_map_kind(scene)
        source = m.drivable_rings if kind == MapKind.DRIVABLE_AREA else m.road_edges
        near = _rings_near(source, origins, config.map_radius)
        area = _map_boundary(kind, near)
        cl_xy, cl_yaw, cl_id = _centerline_points(m)
        box = _polyline_box(origins, config)
        resampled = _resampled_map_polylines(m, config.polyline_spacing, box)
        if kind == MapKind.DRIVABLE_AREA and not m.road_edges and config.edges_from_drivable_area:
            rings = [(ring, True) for ring in near]
            resampled.extend(
                (_ROAD_EDGE, res) for _, res in _resampled(rings, config.polyline_spacing, box)
            )
        poly_xy, poly_dir, poly_id, poly_type = _polyline_points(resampled)
        return cls(
            area=area,
            map_kind=kind if area is not None else MapKind.NONE,
            centerline_xy=cl_xy,
            centerline_yaw=cl_yaw,
            centerline_id=cl_id,
            poly_xy=poly_xy,
            poly_dir=poly_dir,
            poly_id=poly_id,
            poly_type=poly_type,
        )


def _centerline_points(m: MapData) -> tuple[FloatArray, FloatArray, IntArray]:
    """All centreline points of a map with their traffic direction and source centreline.

    The yaw is the third column of a centreline where it has one (wrapped), else the direction
    :class:`~ontrack.maps.centerlines.Centerlines` gives its points; empty or non-2-D
    centrelines are left out (their index is not reused).

    Returns:
        ``(xy (P, 2), yaw (P,), id (P,))`` float64, float64, int64.
    """
    arrays = [(k, np.asarray(line, dtype=np.float64)) for k, line in enumerate(m.centerlines)]
    kept = [(k, arr) for k, arr in arrays if arr.ndim == 2 and len(arr) > 0]
    if not kept:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
    sizes = np.array([len(arr) for _, arr in kept], dtype=np.int64)
    # (wrap_angle is element-wise: wrapping all stored yaws at once gives each its own value)
    with_yaw = np.array([arr.shape[1] >= 3 for _, arr in kept], dtype=bool)
    yaw = np.empty(int(sizes.sum()))
    if with_yaw.all():
        yaw[:] = wrap_angle(np.concatenate([arr[:, 2] for _, arr in kept]))
    else:
        start = np.concatenate([[0], np.cumsum(sizes)[:-1]]).tolist()
        for (_, arr), a, third in zip(kept, start, with_yaw.tolist(), strict=True):
            if third:
                yaw[a : a + len(arr)] = wrap_angle(arr[:, 2])
            else:
                one = Centerlines.from_polylines([[arr[:, :2]]], dtype=torch.float64)
                yaw[a : a + len(arr)] = one.yaw[0].numpy()
    return (
        np.concatenate([arr[:, :2] for _, arr in kept]),
        yaw,
        np.repeat(np.array([k for k, _ in kept], dtype=np.int64), sizes),
    )


def _is_closed(points: FloatArray) -> bool:
    """Whether a polyline of more than 3 points ends where it starts (x, y exactly)."""
    return len(points) > 3 and bool(np.array_equal(points[0, :2], points[-1, :2]))


def _typed_map_polylines(
    m: MapData,
) -> tuple[list[tuple[int, FloatArray, bool]], list[FloatArray]]:
    """The map's model-input polylines with their type id, and its point features.

    Returns:
        ``(polylines, points)``: ``(type id, points, closed)`` of the lanes and connectors, road
        lines, road edges (closed when they end where they start), crosswalks (closed) and the
        other polylines of two or more points, in that order; and the ``(1, 2)`` single-point
        other features (stop signs), which are not resampled.
    """
    connector = np.asarray(m.centerline_is_connector, dtype=bool)
    polylines: list[tuple[int, FloatArray, bool]] = []
    for k, line in enumerate(m.centerlines):
        is_conn = bool(connector[k]) if k < len(connector) else False
        polylines.append((_CONNECTOR if is_conn else _LANE, line, False))
    polylines.extend((_ROAD_LINE, line, False) for line in m.road_lines)
    for edge in m.road_edges:
        polylines.append((_ROAD_EDGE, edge, _is_closed(np.asarray(edge))))
    polylines.extend((_CROSSWALK, line, True) for line in m.crosswalks)
    points: list[FloatArray] = []
    for other in m.other_polylines:
        o = np.asarray(other, dtype=np.float64)
        if len(o) == 1:
            points.append(o[:, :2].copy())
            continue
        polylines.append((_OTHER, o, _is_closed(o)))
    return polylines, points


def _resampled(
    lines: Sequence[tuple[FloatArray, bool]],
    spacing: float,
    box: tuple[FloatArray, FloatArray] | None,
) -> list[tuple[int, Resampled]]:
    """``(polyline index, (xy, unit))`` of the polylines resampled every ``spacing`` metres.

    Without ``box`` each polyline that resamples to something, whole
    (:func:`resample_polylines`); with it, each run of its samples inside the box
    (:func:`resample_polylines_in_box`).
    """
    if box is None:
        done = resample_polylines(lines, spacing)
        return [(k, res) for k, res in enumerate(done) if res is not None]
    return [(k, (xy, unit)) for k, xy, unit in resample_polylines_in_box(lines, spacing, box)]


def _resampled_map_polylines(
    m: MapData, spacing: float, box: tuple[FloatArray, FloatArray] | None
) -> list[tuple[int, Resampled]]:
    """The map's polylines resampled every ``spacing`` metres, with their type id.

    Given ``box``, only the runs of samples inside it (see :func:`_resampled`); polylines that
    resample to nothing are left out; a point feature comes last as one point with a zero
    direction (given ``box``, only when inside it).
    """
    polylines, points = _typed_map_polylines(m)
    done = _resampled([(line, closed) for _, line, closed in polylines], spacing, box)
    resampled = [(polylines[k][0], res) for k, res in done]
    if box is not None:
        points = [p for p in points if bool(np.all((p[0] >= box[0]) & (p[0] <= box[1])))]
    # a point feature (stop sign) is one point with no direction
    resampled.extend((_OTHER, (p, np.zeros((1, 2)))) for p in points)
    return resampled


def _polyline_points(
    resampled: Sequence[tuple[int, Resampled]],
) -> tuple[FloatArray, FloatArray, IntArray, IntArray]:
    """The points of resampled polylines (or runs of them), concatenated.

    Returns:
        ``(xy (Q, 2), unit (Q, 2), id (Q,), type (Q,))``: a polyline's id is its place in
        ``resampled``.
    """
    if not resampled:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    sizes = np.array([len(res[0]) for _, res in resampled], dtype=np.int64)
    return (
        np.concatenate([res[0] for _, res in resampled]),
        np.concatenate([res[1] for _, res in resampled]),
        np.repeat(np.arange(len(resampled), dtype=np.int64), sizes),
        np.repeat(np.array([t for t, _ in resampled], dtype=np.int64), sizes),
    )
