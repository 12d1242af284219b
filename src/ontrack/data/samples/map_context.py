"""The map side of samples: world-frame map data built once per scene, cropped per sample.

:class:`SceneContext` holds a scene's map boundary, centrelines and map polylines resampled
every ``polyline_spacing`` metres (world frame); :func:`crop_polylines`,
:func:`crop_centerlines` and :func:`crop_area_edges` cut one sample's share of them into its
agent frame (see the package docs of :mod:`ontrack.data.samples` for the window rules);
:func:`has_map_coverage` decides whether map terms apply to the sample's target.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ontrack.data.batch import MAP_COVERAGE_DISTANCE, POLYLINE_TYPES
from ontrack.data.samples import _crop_kernels
from ontrack.data.samples.chunk_boxes import ChunkBoxes
from ontrack.data.samples.config import SampleConfig
from ontrack.data.scene import BoolArray, Float32Array, FloatArray, IntArray, Scene
from ontrack.geometry.frames import wrap_angle
from ontrack.maps.boundary import DrivableArea, OrientedBoundary, RoadEdges
from ontrack.maps.centerlines import Centerlines
from ontrack.maps.queries import signed_distance

_LANE, _CONNECTOR, _ROAD_LINE, _ROAD_EDGE, _CROSSWALK, _OTHER = range(6)
assert POLYLINE_TYPES[_CROSSWALK] == "CROSSWALK"

#: Metres added to every crop's reach when asking a :class:`ChunkBoxes` for candidate rows, so
#: that no row the exact test accepts (up to float64 rounding, ~1e-10 m here) is left out.
_REACH_MARGIN = 1.0


def _resample_polylines(
    lines: Sequence[tuple[Any, bool]],
    spacing: float,
    box: tuple[FloatArray, FloatArray] | None = None,
) -> list[tuple[FloatArray, FloatArray] | None]:
    """Points every ``spacing`` metres along each polyline and the unit direction at each.

    Args:
        lines: ``(points, closed)`` per polyline, points ``(N, >=2)`` (extra columns ignored). A
            closed polyline gets its first point appended when its last one differs.
        spacing: distance between samples along each polyline, metres (> 0).
        box: optional ``(lo (2,), hi (2,))``: a polyline whose vertices' bounding box misses
            this box (so every one of its samples does) is left out (None) unresampled.

    Returns:
        Per polyline ``(xy (K, 2), unit (K, 2))``, samples at arc lengths ``0, spacing, ...``
        (an open polyline also at its end), or None for an empty or non-finite polyline, one
        with fewer than two distinct points, or one outside ``box``. Consecutive duplicate
        points are dropped first.

    All polylines go through each array operation together; only the running sums and the
    searches run per polyline (a sum over the concatenation would round differently), so each
    result is bit for bit what the polyline would give on its own.
    """
    out: list[tuple[FloatArray, FloatArray] | None] = [None] * len(lines)
    arrays = [np.asarray(points, dtype=np.float64)[:, :2] for points, _ in lines]
    sizes = np.array([len(a) for a in arrays], dtype=np.int64)
    if not sizes.any():
        return out
    raw = np.concatenate(arrays)
    raw_start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    nonempty = sizes > 0
    all_rows = bool(np.isfinite(raw).all())  # every row of every polyline is resampled
    if all_rows:
        finite = nonempty
    else:
        finite_rows = np.isfinite(raw[:, 0]) & np.isfinite(raw[:, 1])
        finite = np.zeros(len(lines), dtype=bool)
        finite[nonempty] = np.logical_and.reduceat(finite_rows, raw_start[nonempty])
    if box is not None:
        # (a non-finite polyline's NaN box meets nothing; it is left out either way)
        lo = np.minimum.reduceat(raw, raw_start[nonempty], axis=0)
        hi = np.maximum.reduceat(raw, raw_start[nonempty], axis=0)
        meets = np.zeros(len(lines), dtype=bool)
        meets[nonempty] = np.all(lo <= box[1], axis=1) & np.all(hi >= box[0], axis=1)
        finite = finite & meets
        all_rows = all_rows and bool(meets[nonempty].all())
    closed = np.array([c for _, c in lines], dtype=bool)
    last = raw_start + sizes - 1
    ends_differ = np.zeros(len(lines), dtype=bool)
    multi = finite & (sizes > 1)
    ends_differ[multi] = np.any(raw[raw_start[multi]] != raw[last[multi]], axis=1)
    close = closed & multi & ends_differ
    line_of = np.repeat(np.arange(len(lines)), sizes)
    if all_rows and not close.any():
        p = raw
    else:
        # Rows of the finite polylines, each closed one followed by its first point again.
        take = np.flatnonzero(np.repeat(finite, sizes))
        line_of = line_of[take]
        insert_at = np.searchsorted(take, last[close], side="right")
        take = np.insert(take, insert_at, raw_start[close])
        line_of = np.insert(line_of, insert_at, np.flatnonzero(close))
        p = raw[take]
    if len(p) == 0:
        return out
    first = np.ones(len(p), dtype=bool)
    first[1:] = line_of[1:] != line_of[:-1]
    keep = first.copy()
    keep[1:] |= (p[1:, 0] != p[:-1, 0]) | (p[1:, 1] != p[:-1, 1])
    if not keep.all():
        p, line_of, first = p[keep], line_of[keep], first[keep]
    starts = np.flatnonzero(first)
    counts = np.diff(np.concatenate([starts, [len(p)]]))
    seg_all = p[1:] - p[:-1]
    length_all = np.hypot(seg_all[:, 0], seg_all[:, 1])
    cum = np.zeros(len(p))
    pieces_point, pieces_s = [], []
    for k, a, n in zip(line_of[starts].tolist(), starts.tolist(), counts.tolist(), strict=True):
        if n < 2:
            continue
        cum_k = cum[a : a + n]
        cum_k[1:] = np.cumsum(length_all[a : a + n - 1])
        total = float(cum_k[-1])
        s = np.arange(0.0, total, spacing)
        if not lines[k][1] and total - s[-1] > 1e-9:
            s = np.concatenate([s, [total]])
        idx = np.minimum(np.maximum(np.searchsorted(cum_k, s, side="right") - 1, 0), n - 2)
        pieces_point.append((k, a + idx))
        pieces_s.append(s)
    if not pieces_point:
        return out
    row = np.concatenate([r for _, r in pieces_point])  # point at each sample's segment start
    s_all = np.concatenate(pieces_s)
    seg, length = seg_all[row], length_all[row]
    t = (s_all - cum[row]) / length
    xy = p[row] + t[:, None] * seg
    unit = seg / length[:, None]
    at = 0
    for k, r in pieces_point:
        out[k] = (xy[at : at + len(r)], unit[at : at + len(r)])
        at += len(r)
    return out


def _rings_near(
    rings: Sequence[FloatArray], origins: FloatArray | None, radius: float
) -> Sequence[FloatArray]:
    """The rings (or polylines) whose bounding box meets the box around ``origins`` + ``radius``."""
    if origins is None or len(origins) == 0 or not rings:
        return rings
    lo = origins.min(0) - radius
    hi = origins.max(0) + radius
    kept = []
    for r in rings:
        a = np.asarray(r)[:, :2]
        if np.all(a.max(0) >= lo) and np.all(a.min(0) <= hi):
            kept.append(r)
    return kept


_AREA_CACHE: OrderedDict[tuple[str, bytes, float], tuple[OrientedBoundary, list[Any]]] = (
    OrderedDict()
)
_AREA_CACHE_SIZE = 8


def _boundary_and_ring_lines(
    kind: str, polylines: Sequence[FloatArray], spacing: float
) -> tuple[OrientedBoundary | None, list[tuple[FloatArray, FloatArray]]]:
    """World map boundary of one kind and, for rings, the rings resampled as polylines, memoised.

    ``kind`` ``"drivable_area"``: ``polylines`` are rings (:meth:`DrivableArea.from_rings`);
    ``"road_edges"``: oriented road-edge polylines (:meth:`RoadEdges.from_polylines`, which
    already enter the model-input polylines as road edges, so no lines are returned).

    Scenes of one recording often share their map (the nuScenes prediction samples of one scene
    carry the same 500 m of rings), so the last few results are kept, keyed by the kind and a
    digest of the coordinates.
    """
    if not polylines:
        return None, []
    h = hashlib.blake2b(digest_size=16)
    for r in polylines:
        a = np.ascontiguousarray(np.asarray(r, dtype=np.float64)[:, :2])
        h.update(np.int64(len(a)).tobytes())
        h.update(a.tobytes())
    key = (kind, h.digest(), float(spacing))
    hit = _AREA_CACHE.get(key)
    if hit is not None:
        _AREA_CACHE.move_to_end(key)
        return hit
    boundary: OrientedBoundary
    lines: list[tuple[FloatArray, FloatArray]] = []
    if kind == "road_edges":
        boundary = RoadEdges.from_polylines([list(polylines)], dtype=torch.float64)
    else:
        boundary = DrivableArea.from_rings([list(polylines)], dtype=torch.float64)
        lines = [
            res
            for res in _resample_polylines([(r, True) for r in polylines], spacing)
            if res is not None
        ]
    _AREA_CACHE[key] = (boundary, lines)
    while len(_AREA_CACHE) > _AREA_CACHE_SIZE:
        _AREA_CACHE.popitem(last=False)
    return boundary, lines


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
        + _REACH_MARGIN
    )
    return origins.min(0) - reach, origins.max(0) + reach


def _meets(points: FloatArray, box: tuple[FloatArray, FloatArray]) -> bool:
    """Whether the bounding box of ``points`` ``(N, 2)`` meets ``box``."""
    return bool(np.all(points.min(0) <= box[1]) and np.all(points.max(0) >= box[0]))


def scene_map_kind(scene: Scene) -> str:
    """The :data:`~ontrack.data.samples.MAP_KINDS` entry of a scene's samples (rings first)."""
    if scene.map.drivable_rings:
        return "drivable_area"
    if scene.map.road_edges:
        return "road_edges"
    return "none"


@dataclass(frozen=True)
class SceneContext:
    """World-frame map data of one scene, built once and shared by all its samples.

    Attributes:
        area: the scene's map boundary (``B = 1``, float64, world frame): a
            :class:`DrivableArea` when the scene has rings, else its :class:`RoadEdges`, else
            None.
        map_kind: which (:data:`~ontrack.data.samples.MAP_KINDS`).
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
    map_kind: str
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
                where the polyline changes, so the others' pieces are the same.
        """
        m = scene.map
        kind = scene_map_kind(scene)
        source = m.drivable_rings if kind == "drivable_area" else m.road_edges
        near = _rings_near(source, origins, config.map_radius)
        area, ring_lines = _boundary_and_ring_lines(kind, near, config.polyline_spacing)
        cl_xy, cl_yaw, cl_id = [], [], []
        for k, line in enumerate(m.centerlines):
            arr = np.asarray(line, dtype=np.float64)
            if arr.ndim != 2 or len(arr) == 0:
                continue
            if arr.shape[1] >= 3:
                yaw = wrap_angle(arr[:, 2])
            else:
                one = Centerlines.from_polylines([[arr[:, :2]]], dtype=torch.float64)
                yaw = one.yaw[0].numpy()
            cl_xy.append(arr[:, :2])
            cl_yaw.append(yaw)
            cl_id.append(np.full(len(arr), k, dtype=np.int64))
        connector = np.asarray(m.centerline_is_connector, dtype=bool)
        kinds: list[tuple[int, Sequence[FloatArray], bool]] = []
        resampled: list[tuple[int, tuple[FloatArray, FloatArray]]] = []
        for k, line in enumerate(m.centerlines):
            is_conn = bool(connector[k]) if k < len(connector) else False
            kinds.append((_CONNECTOR if is_conn else _LANE, [line], False))
        kinds.append((_ROAD_LINE, m.road_lines, False))
        if m.road_edges:
            for edge in m.road_edges:
                e = np.asarray(edge)
                closed = len(e) > 3 and bool(np.array_equal(e[0, :2], e[-1, :2]))
                kinds.append((_ROAD_EDGE, [edge], closed))
        kinds.append((_CROSSWALK, m.crosswalks, True))
        point_features: list[FloatArray] = []
        for other in m.other_polylines:
            o = np.asarray(other, dtype=np.float64)
            if len(o) == 1:
                point_features.append(o[:, :2].copy())
                continue
            closed = len(o) > 3 and bool(np.array_equal(o[0, :2], o[-1, :2]))
            kinds.append((_OTHER, [o], closed))
        flat = [(ptype, line, closed) for ptype, lines, closed in kinds for line in lines]
        done = _resample_polylines(
            [(line, closed) for _, line, closed in flat],
            config.polyline_spacing,
            _polyline_box(origins, config),
        )
        resampled.extend(
            (ptype, res) for (ptype, _, _), res in zip(flat, done, strict=True) if res is not None
        )
        # a point feature (stop sign) is one point with no direction
        resampled.extend((_OTHER, (p, np.zeros((1, 2)))) for p in point_features)
        if not m.road_edges and config.edges_from_drivable_area:
            box = _polyline_box(origins, config)
            resampled.extend(
                (_ROAD_EDGE, res) for res in ring_lines if box is None or _meets(res[0], box)
            )
        xs, ds, ids, types = [], [], [], []
        for pid, (ptype, res) in enumerate(resampled):
            xs.append(res[0])
            ds.append(res[1])
            ids.append(np.full(len(res[0]), pid, dtype=np.int64))
            types.append(np.full(len(res[0]), ptype, dtype=np.int64))

        def cat(parts: list[Any], shape: tuple[int, ...], dtype: Any) -> Any:
            return np.concatenate(parts) if parts else np.zeros(shape, dtype=dtype)

        return cls(
            area=area,
            map_kind=kind if area is not None else "none",
            centerline_xy=cat(cl_xy, (0, 2), np.float64),
            centerline_yaw=cat(cl_yaw, (0,), np.float64),
            centerline_id=cat(cl_id, (0,), np.int64),
            poly_xy=cat(xs, (0, 2), np.float64),
            poly_dir=cat(ds, (0, 2), np.float64),
            poly_id=cat(ids, (0,), np.int64),
            poly_type=cat(types, (0,), np.int64),
        )


def within_distance(query: FloatArray, points: FloatArray, limit: float) -> bool:
    """True if every ``query`` point ``(Q, 2)`` lies within ``limit`` of one of ``points``."""
    lo, hi = query.min(0) - limit, query.max(0) + limit
    near = points[np.all((points >= lo) & (points <= hi), axis=1)]
    if len(near) == 0:
        return False
    best = np.full(len(query), np.inf)
    for start in range(0, len(near), 4096):
        chunk = near[start : start + 4096]
        best = np.minimum(best, ((query[:, None, :] - chunk[None, :, :]) ** 2).sum(-1).min(1))
    return bool(best.max() <= limit * limit)


def crop_polylines(
    ctx: SceneContext, origin: FloatArray, yaw: float, cfg: SampleConfig
) -> tuple[Float32Array, Float32Array, IntArray, BoolArray]:
    """The model-input map pieces of one sample, in its agent frame.

    Returns:
        ``(position (L, S, 2), direction (L, S, 2), type (L,), valid (L, S))``: the
        ``max_polylines`` pieces of ``polyline_points`` points inside the sample's polyline
        window, nearest to ``origin`` first; unused slots zero and invalid.
    """
    lcount, spts = cfg.max_polylines, cfg.polyline_points
    pos = np.zeros((lcount, spts, 2), dtype=np.float32)
    direc = np.zeros((lcount, spts, 2), dtype=np.float32)
    ptype = np.zeros(lcount, dtype=np.int64)
    valid = np.zeros((lcount, spts), dtype=bool)
    if len(ctx.poly_xy) == 0:
        return pos, direc, ptype, valid
    half = cfg.polyline_window_half_size
    ahead = cfg.polyline_window_ahead
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
    centre = origin + ahead * np.array([cos_yaw, sin_yaw])
    rows = ctx.poly_boxes.rows_near(centre, math.sqrt(2.0) * half + _REACH_MARGIN)
    # (the circle around the centre holds the square window: corners at half * sqrt(2))
    limit_sq = 2.0 * half * half + 1e-9
    idx, x, y = _crop_kernels.window_points(
        rows,
        ctx.poly_xy,
        float(centre[0]),
        float(centre[1]),
        limit_sq,
        float(origin[0]),
        float(origin[1]),
        cos_yaw,
        sin_yaw,
        ahead,
        half,
    )
    if len(idx) == 0:
        return pos, direc, ptype, valid
    piece, slot, piece_starts = _crop_kernels.split_pieces(idx, ctx.poly_id, spts)
    piece_dist = np.minimum.reduceat(np.hypot(x, y), piece_starts)
    order = np.argsort(piece_dist, kind="stable")[:lcount]
    rank = np.full(len(piece_starts), -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    _crop_kernels.fill_pieces(
        rank,
        piece,
        slot,
        idx,
        x,
        y,
        ctx.poly_dir,
        ctx.poly_type,
        cos_yaw,
        sin_yaw,
        pos,
        direc,
        ptype,
        valid,
    )
    return pos, direc, ptype, valid


def crop_centerlines(
    ctx: SceneContext, origin: FloatArray, yaw: float, radius: float
) -> tuple[Float32Array, Float32Array, IntArray]:
    """Centreline points within ``radius`` of ``origin``, in the agent frame.

    Returns:
        ``(points (C, 2), yaw (C,), polyline (C,))``: polyline ids are contiguous runs from 0
        (a new run where the source line changes or points were cut away).
    """
    rows = ctx.centerline_boxes.rows_near(origin, radius + _REACH_MARGIN)
    dx, dy = _crop_kernels.offsets_from(rows, ctx.centerline_xy, float(origin[0]), float(origin[1]))
    inside = np.hypot(dx, dy) <= radius
    idx, xy, run = _crop_kernels.kept_points(
        rows, inside, dx, dy, ctx.centerline_id, math.cos(yaw), math.sin(yaw)
    )
    heading = wrap_angle(ctx.centerline_yaw[idx] - yaw).astype(np.float32)
    return xy, heading, run


def crop_area_edges(
    ctx: SceneContext, origin: FloatArray, yaw: float, radius: float
) -> Float32Array:
    """The ``(E, 4, 2)`` edge arrays of the map boundary cropped to ``radius``, agent frame.

    Empty when the scene has no map boundary (see
    :meth:`~ontrack.maps.boundary.OrientedBoundary.edge_arrays` for the rows).
    """
    if radius <= 0:
        raise ValueError(f"radius: expected a positive number, got {radius}")
    if ctx.area is None:
        return np.zeros((0, 4, 2), dtype=np.float32)
    # The rows OrientedBoundary.crop keeps (same arithmetic, on the candidate rows only) ...
    rows = ctx.edge_boxes.rows_near(origin, radius + _REACH_MARGIN)
    kept = _crop_kernels.segments_within(
        rows,
        ctx.area_edges[:, 0],
        ctx.area_edges[:, 1],
        float(origin[0]),
        float(origin[1]),
        radius * radius,
    )
    if len(kept) == 0:
        return np.zeros((0, 4, 2), dtype=np.float32)
    # ... moved by to_agent_frame itself, on the same (1, E, 2) tensors as the cropped container
    edges = ctx.area_edges[kept]
    start, end, start_normal, end_normal = (
        torch.from_numpy(np.ascontiguousarray(edges[:, k])).unsqueeze(0) for k in range(4)
    )
    cropped = type(ctx.area)(
        start, end, start_normal, end_normal, mask=torch.ones(1, len(kept), dtype=torch.bool)
    )
    o = torch.as_tensor(origin, dtype=torch.float64).reshape(1, 2)
    y = torch.as_tensor([yaw], dtype=torch.float64)
    return cropped.to_agent_frame(o, y).edge_arrays(0).astype(np.float32)


def _distance_to_segments(start: FloatArray, end: FloatArray) -> float:
    """Distance from the agent-frame origin to the nearest of the segments (inf for none)."""
    if len(start) == 0:
        return math.inf
    a = np.asarray(start, dtype=np.float64)
    ab = np.asarray(end, dtype=np.float64) - a
    length_sq = (ab * ab).sum(1)
    t = np.clip(-(a * ab).sum(1) / np.where(length_sq > 0, length_sq, 1.0), 0.0, 1.0)
    return float(np.hypot(*(a + t[:, None] * ab).T).min())


def has_map_coverage(
    area_edges: Float32Array,
    centerline_points: Float32Array,
    centerline_polyline: IntArray,
    distance: float = MAP_COVERAGE_DISTANCE,
) -> bool:
    """The map-coverage rule of :data:`~ontrack.data.batch.MAP_COVERAGE_DISTANCE` for a sample.

    Args:
        area_edges: ``(E, 4, 2)`` the sample's map boundary edges (agent frame).
        centerline_points: ``(C, 2)`` its centreline points (agent frame).
        centerline_polyline: ``(C,)`` their run ids (consecutive points of one run are joined
            by a segment; a lone point counts as a point).
        distance: the coverage distance, metres.

    Returns:
        True when some centreline comes within ``distance`` of the target's current position
        (the origin) and the position is inside the map boundary or outside it by at most
        ``distance``. A sample with no centreline or no boundary edge has no coverage.
    """
    points = np.asarray(centerline_points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0 or len(area_edges) == 0:
        return False
    # Only the comparisons with `distance` matter, so features whose box lies farther than
    # that (plus a margin over rounding) are left out of the minima.
    reach = distance + _REACH_MARGIN
    joined = np.asarray(centerline_polyline)[1:] == np.asarray(centerline_polyline)[:-1]
    lane_start, lane_end = points[:-1][joined], points[1:][joined]
    near_lane = _crop_kernels.boxes_meet_square(lane_start, lane_end, reach)
    near_point = _crop_kernels.boxes_meet_square(points, points, reach)
    to_lane = min(
        float(np.hypot(points[near_point, 0], points[near_point, 1]).min(initial=math.inf)),
        _distance_to_segments(lane_start[near_lane], lane_end[near_lane]),
    )
    if to_lane > distance:
        return False
    edges = np.asarray(area_edges, dtype=np.float64)
    near_edge = _crop_kernels.boxes_meet_square(edges[:, 0], edges[:, 1], reach)
    if _distance_to_segments(edges[near_edge, 0], edges[near_edge, 1]) <= distance:
        return True
    # farther than `distance` from every edge: covered only from inside (the sign of the
    # signed distance, which follows the nearest edge's pseudo-normals)
    boundary = OrientedBoundary.from_edge_arrays([edges], dtype=torch.float64)
    inside = signed_distance(torch.zeros(1, 1, 2, dtype=torch.float64), boundary)
    return bool(inside.item() < 0)
