"""Argoverse 2 maps (``log_map_archive_*.json``): drivable areas, lanes, road lines, crossings.

The drivable areas (several, overlapping polygons) are unioned with shapely before turning them
into rings, so that their even-odd fill is the union. Centrelines come from the JSON
``centerline`` field where present, else from the two lane boundaries by
:func:`~ontrack.data.readers._polylines.midpoint_centerline` (average of the boundaries resampled
to equal normalised arc length, about 1 m spacing); lane segments with ``is_intersection`` are
connectors. Only lanes whose ``lane_type`` is in ``lane_types`` (default vehicle and bus lanes)
become centrelines; others (bike lanes) are counted in ``attributes["ignored_map_features"]``.
Lane boundaries with a painted mark become road lines (each shared boundary once).
Drivable-area polygons and crossings that cannot bound an area (a non-finite vertex, fewer than
3 distinct vertices, zero area) are left out and counted; a self-intersecting one enters the
union as its even-odd fill.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._files import decoding, load_json
from ontrack.data.readers._polylines import (
    centerlines_with_yaw,
    drop_repeated_points,
    midpoint_centerline,
)
from ontrack.data.readers._rings import polygons_to_rings, usable_rings
from ontrack.data.scene import FloatArray, MapData

__all__ = ["Av2Backend", "Av2MapOptions", "read_av2_map", "uses_av2"]

#: Which library reads Argoverse 2 files: the ``av2`` package, pyarrow/JSON only, or av2 when
#: it is installed.
Av2Backend = Literal["auto", "av2", "plain"]

#: One lane segment: (id, lane type, is_intersection, left boundary, right boundary, left mark,
#: right mark), boundaries ``(N, 2)`` in city metres.
_Lane = tuple[str, str, bool, FloatArray, FloatArray, str, str]


@dataclass(frozen=True)
class Av2MapOptions:
    """How to convert an Argoverse 2 map.

    Attributes:
        lane_types: lane types that become centrelines.
        centerline_spacing: point spacing (m) of centrelines derived from boundaries.
        prefer_json_centerline: use the JSON ``centerline`` where present (else always derive).
    """

    lane_types: tuple[str, ...] = ("VEHICLE", "BUS")
    centerline_spacing: float = 1.0
    prefer_json_centerline: bool = True


def _have_av2() -> bool:
    try:
        import av2.map.map_api  # noqa: F401
    except ImportError:
        return False
    return True


def uses_av2(backend: Av2Backend) -> bool:
    """Whether ``backend`` reads through the ``av2`` package (``"auto"``: when installed)."""
    return backend == "av2" or (backend == "auto" and _have_av2())


def _xyz_list(value: Any, path: Path, name: str) -> FloatArray:
    if not isinstance(value, list) or not value:
        raise DataFormatError(path, name, "a non-empty list of {x, y, z} points", repr(value)[:60])
    try:
        return np.asarray([[float(p["x"]), float(p["y"])] for p in value], dtype=np.float64)
    except (TypeError, KeyError, ValueError) as exc:
        raise DataFormatError(path, name, "points with 'x' and 'y'", repr(value[0])[:60]) from exc


def _load_map_json(path: Path) -> dict[str, Any]:
    obj = load_json(path)
    if not isinstance(obj, dict):
        raise DataFormatError(path, "<root>", "a JSON object", type(obj).__name__)
    das = obj.get("drivable_areas")
    if not isinstance(das, Mapping) or len(das) == 0:
        got = "it missing" if das is None else f"{type(das).__name__} of length {len(das or ())}"
        raise DataFormatError(path, "drivable_areas", "a non-empty dict of drivable areas", got)
    lanes = obj.get("lane_segments")
    if not isinstance(lanes, Mapping):
        got = "it missing" if lanes is None else type(lanes).__name__
        raise DataFormatError(path, "lane_segments", "a dict of lane segments", got)
    return obj


def _boundary_key(xy: FloatArray) -> tuple[float, ...]:
    # Undirected key: neighbouring lanes share a boundary, possibly in opposite directions.
    a = tuple(np.round(xy, 2).ravel().tolist())
    b = tuple(np.round(xy[::-1], 2).ravel().tolist())
    return min(a, b)


def _map_parts_av2(p: Path) -> tuple[list[FloatArray], list[_Lane], list[FloatArray]]:
    """Drivable polygons, lanes and crossings through ``ArgoverseStaticMap.from_json``."""
    from av2.map.map_api import ArgoverseStaticMap

    with decoding(p, "an av2 map", (KeyError, TypeError, ValueError, IndexError)):
        avm = ArgoverseStaticMap.from_json(p)
    da_polys = [
        np.asarray(d.xyz[:, :2], dtype=np.float64) for d in avm.vector_drivable_areas.values()
    ]
    lanes: list[_Lane] = []
    for lid, ls in avm.vector_lane_segments.items():
        lanes.append(
            (
                str(lid),
                str(ls.lane_type.value),
                bool(ls.is_intersection),
                np.asarray(ls.left_lane_boundary.xyz[:, :2], dtype=np.float64),
                np.asarray(ls.right_lane_boundary.xyz[:, :2], dtype=np.float64),
                str(ls.left_mark_type.value),
                str(ls.right_mark_type.value),
            )
        )
    crossings = [
        np.asarray(pc.polygon[:, :2], dtype=np.float64)
        for pc in avm.vector_pedestrian_crossings.values()
    ]
    return da_polys, lanes, crossings


def _map_parts_plain(
    raw: Mapping[str, Any], p: Path
) -> tuple[list[FloatArray], list[_Lane], list[FloatArray]]:
    """Drivable polygons, lanes and crossings parsed from the JSON itself."""
    da_polys: list[FloatArray] = []
    lanes: list[_Lane] = []
    crossings: list[FloatArray] = []
    for key, da in raw["drivable_areas"].items():
        da_polys.append(
            _xyz_list(da.get("area_boundary"), p, f"drivable_areas['{key}'].area_boundary")
        )
    for key, ls in raw["lane_segments"].items():
        w = f"lane_segments['{key}']"
        lanes.append(
            (
                str(ls.get("id", key)),
                str(ls.get("lane_type", "VEHICLE")),
                bool(ls.get("is_intersection", False)),
                _xyz_list(ls.get("left_lane_boundary"), p, f"{w}.left_lane_boundary"),
                _xyz_list(ls.get("right_lane_boundary"), p, f"{w}.right_lane_boundary"),
                str(ls.get("left_lane_mark_type", "NONE")),
                str(ls.get("right_lane_mark_type", "NONE")),
            )
        )
    for key, pc in (raw.get("pedestrian_crossings") or {}).items():
        e1 = _xyz_list(pc.get("edge1"), p, f"pedestrian_crossings['{key}'].edge1")
        e2 = _xyz_list(pc.get("edge2"), p, f"pedestrian_crossings['{key}'].edge2")
        crossings.append(np.concatenate([e1, e2[::-1]], axis=0))
    return da_polys, lanes, crossings


def read_av2_map(
    path: str | os.PathLike[str],
    options: Av2MapOptions | None = None,
    backend: Av2Backend = "auto",
) -> tuple[MapData, dict[str, Any]]:
    """Read an Argoverse 2 ``log_map_archive_*.json`` into :class:`MapData`.

    Args:
        path: the map JSON.
        options: conversion options.
        backend: ``"av2"`` takes drivable areas, lane boundaries and crossings from
            ``av2.map.map_api.ArgoverseStaticMap.from_json`` (the JSON is still read for the
            ``centerline`` field, which av2 does not keep); ``"plain"`` parses the JSON only;
            ``"auto"`` uses av2 when it is installed.

    Returns:
        ``(map_data, info)`` where ``info`` has ``map_feature_counts``, ``ignored_map_features``,
        ``centerlines_derived`` (number derived from boundaries), ``num_drivable_polygons`` and
        ``repairs`` (drivable-area polygons and crossings that cannot bound an area,
        ``"dropped drivable area ring: <reason>"`` -> count, see
        :func:`~ontrack.data.readers._rings.usable_rings`; the scene readers add them to
        the scene's repairs).

    Raises:
        DataFormatError: no or empty ``drivable_areas``, missing ``lane_segments``, malformed
            points; naming the file and field.
    """
    p = Path(path)
    opts = options or Av2MapOptions()
    raw = _load_map_json(p)
    use_av2 = uses_av2(backend)
    da_polys, lanes, crossings = _map_parts_av2(p) if use_av2 else _map_parts_plain(raw, p)

    usable_polys, dropped = usable_rings(da_polys, "drivable area")
    rings = polygons_to_rings(usable_polys)
    lines, line_types = _painted_boundaries(lanes)
    found = _LaneCenterlines.of(lanes, _json_centerlines(raw), opts, p)
    cws, dropped_crossings = usable_rings(crossings, "crosswalk")
    dropped.update(dropped_crossings)
    used = found.used
    used["crosswalk"] = len(cws)
    used["road_line"] = len(lines)
    md = MapData(
        drivable_rings=rings,
        centerlines=tuple(found.centerlines),
        centerline_is_connector=np.asarray(found.connector, dtype=bool),
        road_edges=(),
        road_lines=tuple(lines),
        road_line_types=tuple(line_types),
        crosswalks=tuple(cws),
    )
    info = {
        "map_path": str(p),
        "map_backend": "av2" if use_av2 else "plain",
        "map_feature_counts": dict(used),
        "ignored_map_features": dict(found.ignored),
        "centerlines_derived": found.derived,
        "num_drivable_polygons": len(da_polys),
        "drivable_area_source": "av2-drivable-areas-unioned",
        "repairs": dict(dropped),
    }
    return md, info


def _json_centerlines(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Lane id -> the ``centerline`` field of the lane segments that have a non-empty one."""
    json_centerlines: dict[str, Any] = {}
    for key, ls in raw["lane_segments"].items():
        if isinstance(ls, Mapping) and ls.get("centerline"):
            json_centerlines[str(ls.get("id", key))] = ls["centerline"]
    return json_centerlines


def _painted_boundaries(lanes: Sequence[_Lane]) -> tuple[list[FloatArray], list[str]]:
    """The painted lane boundaries (mark type not ``NONE``/``UNKNOWN``), each boundary once.

    Neighbouring lanes share a boundary, possibly stored in opposite directions: a boundary is
    kept the first time its undirected key (:func:`_boundary_key`) is seen, lane by lane and
    left before right; boundaries under two distinct points are left out.

    Returns:
        ``(lines, types)``: ``(N, 2)`` polylines (repeated points dropped) and mark types.
    """
    lines: list[FloatArray] = []
    line_types: list[str] = []
    seen_lines: set[tuple[float, ...]] = set()
    for _, _, _, left, right, lmark, rmark in lanes:
        for xy, mark in ((left, lmark), (right, rmark)):
            if mark in ("NONE", "UNKNOWN"):
                continue
            xy = drop_repeated_points(xy)
            key = _boundary_key(xy)
            if len(xy) >= 2 and key not in seen_lines:
                seen_lines.add(key)
                lines.append(xy)
                line_types.append(mark)
    return lines, line_types


@dataclass
class _LaneCenterlines:
    """The centrelines of a map's lanes of the kept types.

    Attributes:
        centerlines: ``(N, 3)`` (x, y, yaw) per kept lane.
        connector: per centreline, whether its lane is in an intersection.
        used: ``"lane"`` / ``"connector"`` -> centrelines kept.
        ignored: ``"<type> lane"`` (a type not kept) / ``"degenerate lane"`` -> lanes left out.
        derived: centrelines derived from the lane boundaries.
    """

    centerlines: list[FloatArray] = field(default_factory=list)
    connector: list[bool] = field(default_factory=list)
    used: Counter[str] = field(default_factory=Counter)
    ignored: Counter[str] = field(default_factory=Counter)
    derived: int = 0

    @classmethod
    def of(
        cls,
        lanes: Sequence[_Lane],
        json_centerlines: Mapping[str, Any],
        opts: Av2MapOptions,
        p: Path,
    ) -> _LaneCenterlines:
        """Each lane's JSON ``centerline`` (when preferred and present) or boundary midline.

        Raises:
            DataFormatError: a malformed JSON centreline, naming its lane.
        """
        out = cls()
        lines: list[FloatArray] = []
        for lid, ltype, _, left, right, _, _ in lanes:
            if ltype not in opts.lane_types:
                continue
            if opts.prefer_json_centerline and lid in json_centerlines:
                xy = _xyz_list(json_centerlines[lid], p, f"lane_segments['{lid}'].centerline")
            else:
                xy = midpoint_centerline(left, right, spacing=opts.centerline_spacing)
                out.derived += 1
            lines.append(xy)
        with_yaw = iter(centerlines_with_yaw(lines))  # all lanes' yaws at once
        for _, ltype, is_int, _, _, _, _ in lanes:
            if ltype not in opts.lane_types:
                out.ignored[f"{ltype} lane"] += 1
                continue
            cl = next(with_yaw)
            if cl is None:
                out.ignored["degenerate lane"] += 1
                continue
            out.centerlines.append(cl)
            out.connector.append(is_int)
            out.used["connector" if is_int else "lane"] += 1
        return out
