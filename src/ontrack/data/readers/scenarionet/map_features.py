"""ScenarioNet map features -> :class:`~ontrack.data.scene.MapData`.

How the map is built:

- drivable area: the features whose id starts with ``boundary_`` are closed rings whose even-odd
  fill is the drivable area (this is how the nuScenes prediction samples carry it). They are
  used when ``use_boundary_rings`` allows (see
  :class:`~ontrack.data.readers.scenarionet.options.ScenarioNetOptions`), or replaced by
  rings supplied by the caller.
- road edges: ``ROAD_EDGE_*`` features with a ``polyline`` (Waymo-style sources, which have no
  drivable polygons; Waymo's ``ROAD_EDGE_BOUNDARY`` and ``ROAD_EDGE_MEDIAN``). Their
  orientation (road on the left) is fixed here, at conversion time, by one rule
  (:func:`~ontrack.data.readers.scenarionet.options.road_edge_orientation_rule`): sources in
  :data:`~ontrack.data.readers.scenarionet.options.SOURCE_ORIENTED_DATASETS` (Waymo,
  whose road edges are stored with the road on their left, the convention of Waymo's own
  offroad metric) keep the stored orientation; any other source is oriented by
  :func:`~ontrack.data.readers._road_edges.orient_road_edges` (the nearest lane-centreline point
  to each edge segment must lie on the segment's left; a length-weighted majority vote decides,
  per polyline, whether to reverse it). On the Waymo sample scenarios the stored orientation
  puts every valid future point of every vehicle target on the road side and the reverse puts
  none there; the vote, on the stored polylines, would reverse 2 of 147, one of them (feature
  142) the middle piece of a chain of three that meet head to tail, so there the vote and not
  the source is wrong (on the joined chains it reverses 1 of 88, by a 0.52 majority, with no
  vehicle within 10 m to tell). Before either, polylines that continue each other head to
  tail are joined into one (:func:`~ontrack.data.readers._road_edges.join_polyline_chains`;
  count in ``scene.attributes["road_edges_joined"]``), so that a joint is an ordinary vertex
  of the signed distance and not two free ends. ``ROAD_EDGE_*`` features that only have a
  ``polygon`` (nuScenes sidewalks) are not edges; they are kept in
  ``scene.attributes["sidewalk_polygons"]``.
- centrelines: ``LANE_SURFACE_STREET`` and ``LANE_FREEWAY`` polylines; yaw is recomputed from
  the xy geometry (a third column is never trusted as yaw: it is elevation for Waymo and a stored
  heading for nuScenes). ``LANE_SURFACE_UNSTRUCTURE`` (nuScenes lane connectors) are centrelines
  with ``centerline_is_connector=True``.
- road lines: other ``ROAD_LINE_*`` polylines; crosswalks: ``CROSSWALK`` polygons.
- rings (boundary rings, crosswalks) that cannot bound an area (a non-finite vertex, fewer
  than 3 distinct vertices, zero area) are left out and counted in the scene's repairs
  (``"dropped boundary ring: fewer than 3 distinct vertices"``, ...), which the readers' counts
  report; a self-intersecting ring is kept and filled even-odd.
- model-input-only features (``MapData.other_polylines``, never used by the losses): bike
  lanes (``LANE_BIKE_LANE`` polylines), driveways (``DRIVEWAY`` polygons, closed) and stop
  signs (``STOP_SIGN`` positions, one point each).
- anything else (speed bumps, ...) is counted in ``scene.attributes["ignored_map_features"]``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._polylines import (
    centerline_with_yaw,
    centerlines_with_yaw,
    drop_repeated_points,
)
from ontrack.data.readers._rings import open_ring, usable_rings
from ontrack.data.readers._road_edges import (
    EdgeOrientation,
    join_polyline_chains,
    orient_road_edges,
)
from ontrack.data.readers.scenarionet.loading import field_of, float_array
from ontrack.data.readers.scenarionet.options import (
    ScenarioNetOptions,
    road_edge_orientation_rule,
)
from ontrack.data.scene import FloatArray, MapData

__all__ = ["convert_map"]

CENTERLINE_TYPES = frozenset({"LANE_SURFACE_STREET", "LANE_FREEWAY"})
CONNECTOR_TYPES = frozenset({"LANE_SURFACE_UNSTRUCTURE"})
CROSSWALK_TYPES = frozenset({"CROSSWALK"})
OTHER_POLYLINE_TYPES = frozenset({"LANE_BIKE_LANE"})
OTHER_POLYGON_TYPES = frozenset({"DRIVEWAY"})
OTHER_POINT_TYPES = frozenset({"STOP_SIGN"})


def _polyline(feat: Mapping[str, Any], key: str, path: Path, where: str) -> FloatArray:
    a = float_array(field_of(feat, key, path, where), path, f"{where}.{key}", [(None, None)])
    if a.shape[1] < 2:
        raise DataFormatError(path, f"{where}.{key}", "shape (N, 2|3)", f"shape {a.shape}")
    return a[:, :2]


def _other_feature(
    feat: Mapping[str, Any], ftype: str, path: Path, where: str
) -> FloatArray | None:
    """A model-input-only feature as a polyline, closed polygon or ``(1, 2)`` point."""
    if ftype in OTHER_POINT_TYPES:
        point = float_array(
            field_of(feat, "position", path, where), path, f"{where}.position", [(None,)]
        )
        if len(point) < 2:
            raise DataFormatError(path, f"{where}.position", "shape (2|3,)", f"shape {point.shape}")
        return point[None, :2].copy()
    if ftype in OTHER_POLYGON_TYPES:
        ring = open_ring(_polyline(feat, "polygon", path, where))
        return None if ring is None else np.concatenate([ring, ring[:1]])
    return _line(feat, path, where)


def _line(feat: Mapping[str, Any], path: Path, where: str) -> FloatArray | None:
    """The feature's ``polyline`` without repeated points; None when under 2 points remain."""
    line = drop_repeated_points(_polyline(feat, "polyline", path, where))
    return line if len(line) >= 2 else None


def _drivable_rings(
    options: ScenarioNetOptions,
    use_rings: bool,
    boundary: list[FloatArray],
    has_edges: bool,
    used: Counter[str],
    ignored: Counter[str],
) -> tuple[tuple[FloatArray, ...], str]:
    """The drivable rings of a scenario and where they come from (counting the boundary rings).

    Caller-supplied rings win; else the ``boundary_*`` rings when allowed; else, with road
    edges, no rings (the drivable area is the road side of the edges, ``"road_edges"``); else
    none (``"none"``). Unused or replaced boundary rings are counted in ``ignored``.
    """
    if options.drivable_rings is None and not (use_rings and boundary) and has_edges:
        if boundary:
            ignored["boundary_ring_unused"] += len(boundary)
        return (), "road_edges"  # the road side of the edges
    if options.drivable_rings is not None:
        if boundary:
            ignored["boundary_ring_replaced"] += len(boundary)
        return tuple(options.drivable_rings), "external"
    if use_rings and boundary:
        used["boundary_ring"] += len(boundary)
        return tuple(boundary), "boundary_rings"
    if boundary:
        ignored["boundary_ring_unused"] += len(boundary)
    return (), "none"


def convert_map(
    raw: Mapping[str, Any], path: Path, options: ScenarioNetOptions, legacy: bool, dataset: str
) -> tuple[MapData, dict[str, Any]]:
    """Convert ``raw["map_features"]`` (see the module docs).

    Args:
        raw: the scenario dict.
        path: its file, for error messages.
        options: conversion options.
        legacy: whether the file comes from the older nuScenes converter
            (:func:`~ontrack.data.readers.scenarionet.options.is_legacy_nuscenes`).
        dataset: ``metadata.dataset``.

    Returns:
        ``(map_data, attributes)``, the scene attributes ``repairs`` (rings that could not be
            used, ``"dropped boundary ring: <reason>"`` / ``"dropped crosswalk ring: ..."`` ->
            count, see :func:`~ontrack.data.readers._rings.usable_rings`),
            ``drivable_area_source``,
        ``road_edges_joined``, ``road_edge_orientation_rule``, ``road_edge_orientation``,
        ``road_edges_undecided``, ``sidewalk_polygons``, ``map_feature_counts``,
        ``ignored_map_features`` and ``legacy_nuscenes_converter``.

    Raises:
        DataFormatError: a missing key or wrong shape, naming the feature.
    """
    feats = field_of(raw, "map_features", path, "")
    if not isinstance(feats, Mapping):
        raise DataFormatError(path, "map_features", "a dict", type(feats).__name__)
    use_rings = options.use_boundary_rings
    if use_rings is None:
        use_rings = not legacy
    legacy_conn = options.legacy_connectors
    if legacy_conn is None:
        legacy_conn = legacy
    found = _Features(path, legacy_conn, _centerline_rows(feats, path))
    for index, (fid, feat) in enumerate(feats.items()):
        found.add(str(fid), feat, index)

    # rings the drivable area or the crosswalks cannot use are counted as repairs of the scene
    boundary, dropped = usable_rings(found.boundary, "boundary")
    crosswalks, dropped_crosswalks = usable_rings(found.crosswalks, "crosswalk")
    dropped.update(dropped_crosswalks)
    found.used["crosswalk"] += len(crosswalks)
    attrs: dict[str, Any] = {"repairs": dict(dropped)}
    rings, attrs["drivable_area_source"] = _drivable_rings(
        options, use_rings, boundary, bool(found.edges), found.used, found.ignored
    )
    rule = road_edge_orientation_rule(dataset, options.orient_road_edges)
    edges, orientation, attrs["road_edges_joined"] = _joined_oriented_edges(
        found.edges, found.centerlines, rule, options.road_edge_search_radius
    )
    attrs["road_edge_orientation_rule"] = rule
    attrs["road_edge_orientation"] = orientation
    attrs["road_edges_undecided"] = sum(not o.decided for o in orientation)
    attrs["sidewalk_polygons"] = tuple(found.sidewalks)
    attrs["map_feature_counts"] = dict(found.used)
    attrs["ignored_map_features"] = dict(found.ignored)
    attrs["legacy_nuscenes_converter"] = legacy
    md = MapData(
        drivable_rings=rings,
        centerlines=tuple(found.centerlines),
        centerline_is_connector=np.asarray(found.connector, dtype=bool),
        road_edges=edges,
        road_lines=tuple(found.lines),
        road_line_types=tuple(found.line_types),
        crosswalks=tuple(crosswalks),
        other_polylines=tuple(found.others),
        other_polyline_types=tuple(found.other_types),
    )
    return md, attrs


def _centerline_rows(feats: Mapping[Any, Any], path: Path) -> dict[int, FloatArray | None]:
    """The centrelines of ``feats`` with their yaw, all computed together, by feature position.

    The features :meth:`_Features.add` will take as centrelines, each
    :func:`~ontrack.data.readers._polylines.centerline_with_yaw` of its polyline (None: under two
    distinct points). A feature whose polyline is malformed is left out, so that its error is
    raised when it is added, in file order.
    """
    where: list[int] = []
    lines: list[FloatArray] = []
    for index, (fid, feat) in enumerate(feats.items()):
        if not isinstance(feat, Mapping) or "type" not in feat:
            continue
        if str(fid).startswith("boundary_") and "polyline" in feat:
            continue  # a boundary ring, whatever its type
        if str(feat["type"]) not in CENTERLINE_TYPES | CONNECTOR_TYPES:
            continue
        try:
            lines.append(_polyline(feat, "polyline", path, f"map_features['{fid}']"))
        except DataFormatError:
            continue
        where.append(index)
    return dict(zip(where, centerlines_with_yaw(lines), strict=True))


@dataclass
class _Features:
    """A scenario's map features, sorted by kind as they are read (see the module docs).

    Attributes:
        path: the scenario file, for error messages.
        legacy_connectors: a centreline with ``speed_limit_kmh`` and no ``polygon`` is a
            connector (the older nuScenes converter's lane connectors).
        centerline_rows: feature position -> its centreline with yaw, computed beforehand
            (:func:`_centerline_rows`); a centreline not there is computed when added.
        boundary: the ``boundary_*`` rings as stored (not yet checked).
        crosswalks: the crosswalk polygons as stored (not yet checked).
        centerlines: ``(N, 3)`` centrelines with recomputed yaw.
        connector: per centreline, whether it is an intersection connector.
        edges: ``ROAD_EDGE_*`` polylines (repeated points dropped), as stored.
        lines: road-line polylines; line_types: their types.
        others: model-input-only features; other_types: their types.
        sidewalks: ``ROAD_EDGE_*`` polygons.
        used: kind -> features used; ignored: kind -> features left out.
    """

    path: Path
    legacy_connectors: bool
    centerline_rows: dict[int, FloatArray | None] = field(default_factory=dict)
    boundary: list[FloatArray] = field(default_factory=list)
    crosswalks: list[FloatArray] = field(default_factory=list)
    centerlines: list[FloatArray] = field(default_factory=list)
    connector: list[bool] = field(default_factory=list)
    edges: list[FloatArray] = field(default_factory=list)
    lines: list[FloatArray] = field(default_factory=list)
    line_types: list[str] = field(default_factory=list)
    others: list[FloatArray] = field(default_factory=list)
    other_types: list[str] = field(default_factory=list)
    sidewalks: list[FloatArray] = field(default_factory=list)
    used: Counter[str] = field(default_factory=Counter)
    ignored: Counter[str] = field(default_factory=Counter)

    def add(self, fid: str, feat: Mapping[str, Any], index: int = -1) -> None:
        """Sort feature ``fid`` (at ``index`` in the file's features) into its kind, or count it.

        Raises:
            DataFormatError: a missing key or wrong shape, naming the feature.
        """
        path, where = self.path, f"map_features['{fid}']"
        ftype = str(field_of(feat, "type", path, where))
        if fid.startswith("boundary_") and "polyline" in feat:
            self.boundary.append(_polyline(feat, "polyline", path, where))
        elif ftype in CENTERLINE_TYPES or ftype in CONNECTOR_TYPES:
            self._add_centerline(feat, ftype, where, index)
        elif ftype.startswith("ROAD_EDGE"):
            self._add_road_edge(feat, ftype, where)
        elif ftype.startswith("ROAD_LINE"):
            line = _line(feat, path, where)
            if line is None:
                self.ignored[f"degenerate_{ftype}"] += 1
                return
            self.lines.append(line)
            self.line_types.append(ftype)
            self.used["road_line"] += 1
        elif ftype in CROSSWALK_TYPES:
            self.crosswalks.append(_polyline(feat, "polygon", path, where))
        elif ftype in OTHER_POLYLINE_TYPES | OTHER_POLYGON_TYPES | OTHER_POINT_TYPES:
            shape = _other_feature(feat, ftype, path, where)
            if shape is None:
                self.ignored[f"degenerate_{ftype}"] += 1
                return
            self.others.append(shape)
            self.other_types.append(ftype)
            self.used[ftype.lower()] += 1
        else:
            self.ignored[ftype] += 1

    def _add_centerline(self, feat: Mapping[str, Any], ftype: str, where: str, index: int) -> None:
        """A lane or connector centreline (ignored when under two distinct points)."""
        if index in self.centerline_rows:
            cl = self.centerline_rows[index]
        else:
            cl = centerline_with_yaw(_polyline(feat, "polyline", self.path, where))
        if cl is None:
            self.ignored[f"degenerate_{ftype}"] += 1
            return
        is_conn = ftype in CONNECTOR_TYPES or (
            self.legacy_connectors and "speed_limit_kmh" in feat and "polygon" not in feat
        )
        self.centerlines.append(cl)
        self.connector.append(is_conn)
        self.used["connector" if is_conn else "lane"] += 1

    def _add_road_edge(self, feat: Mapping[str, Any], ftype: str, where: str) -> None:
        """A ``ROAD_EDGE_*`` feature: a road edge with a ``polyline``, a sidewalk ``polygon``."""
        if "polyline" in feat:
            edge = _line(feat, self.path, where)
            if edge is None:
                self.ignored[f"degenerate_{ftype}"] += 1
                return
            self.edges.append(edge)
            self.used["road_edge"] += 1
        elif "polygon" in feat:
            self.sidewalks.append(_polyline(feat, "polygon", self.path, where))
            self.used["sidewalk_polygon"] += 1
        else:
            raise DataFormatError(self.path, where, "a 'polyline' or 'polygon'", "neither")


def _joined_oriented_edges(
    edges: list[FloatArray], centerlines: list[FloatArray], rule: str, search_radius: float
) -> tuple[tuple[FloatArray, ...], tuple[EdgeOrientation, ...], int]:
    """The road edges joined head to tail and, under the ``"nearest lane"`` rule, oriented.

    Returns:
        ``(edges, orientation, joined)``: the edges; one
        :class:`~ontrack.data.readers._road_edges.EdgeOrientation` per edge when they were
        oriented, else none; and the number of pieces appended to another
        (:func:`~ontrack.data.readers._road_edges.join_polyline_chains`).
    """
    chains, joined = join_polyline_chains(edges)
    if chains and rule == "nearest lane":
        oriented, orientation = orient_road_edges(chains, centerlines, max_distance=search_radius)
        return oriented, orientation, joined
    return chains, (), joined
