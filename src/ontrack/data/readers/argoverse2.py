"""Readers for Argoverse 2: motion-forecasting scenarios and annotated sensor logs.

Motion-forecasting scenario (one directory per scenario)::

    scenario_<id>.parquet          one row per (track, timestep): observed, track_id, object_type,
                                   object_category, timestep, position_x/y, heading, velocity_x/y,
                                   scenario_id, start/end_timestamp, num_timestamps,
                                   focal_track_id, city
    log_map_archive_<id>.json      drivable_areas, lane_segments (with centerline), pedestrian
                                   crossings, all in city coordinates

110 steps at 10 Hz: 50 observed (``current_index = 49``) and 60 future. Targets are the focal
track and the scored tracks (``object_category`` 3 and 2); the recording vehicle is the track
``"AV"``. AV2 scenarios carry no box sizes: sizes are nominal per object type
(:data:`NOMINAL_SIZE`, flagged by ``attributes["size_is_nominal"]``).

Sensor log (one directory per log)::

    annotations*.feather           3D cuboids in the EGO frame per lidar sweep (timestamp_ns),
                                   track_uuid, category, length/width/height_m, qw..qz, tx..tz_m
    city_SE3_egovehicle.feather    ego poses (city <- ego) per timestamp_ns
    map/log_map_archive_*.json     drivable_areas and lane_segments with left/right boundaries
                                   (no centerline field)

Boxes are moved to the city frame with the ego pose of the same timestamp: position
``R_pose @ t_box + t_pose`` and heading ``yaw(R_pose @ R_box)`` (the yaw of the box's x axis).
The time grid is that of the log's sweeps (10 Hz): step ``k`` is the sweep ``k`` nominal 0.1 s
periods after the first one (the sweeps jitter by a few ms; the actual times are kept in
``attributes["timestamp_ns"]``). The ego vehicle is a track too (the sdc): taken from an
``EGO_VEHICLE`` annotation track where the file has one, otherwise built from the poses with
:data:`EGO_SIZE`. Velocities are finite differences of the city positions over the actual sweep
times (central where both neighbours are valid, one-sided at track ends, zero for a single
observation).

Maps, both kinds: the drivable areas (several, overlapping polygons) are unioned with shapely
before turning them into rings, so that their even-odd fill is the union. Centrelines come from
the JSON ``centerline`` field where present, else from the two lane boundaries by
:func:`~ontrack.data.readers._geometry.midpoint_centerline` (average of the boundaries resampled
to equal normalised arc length, about 1 m spacing); lane segments with ``is_intersection`` are
connectors. Only lanes whose ``lane_type`` is in ``lane_types`` (default vehicle and bus lanes)
become centrelines; others (bike lanes) are counted in ``attributes["ignored_map_features"]``.
Lane boundaries with a painted mark become road lines (each shared boundary once).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._geometry import (
    centerline_with_yaw,
    drop_repeated_points,
    midpoint_centerline,
    open_ring,
    polygons_to_rings,
    wrap_angle,
)
from ontrack.data.scene import BoolArray, FloatArray, MapData, Scene, Tracks

__all__ = [
    "AV2_LOG_SOURCE",
    "AV2_SCENARIO_SOURCE",
    "EGO_SIZE",
    "NOMINAL_SIZE",
    "Av2MapOptions",
    "find_log_files",
    "find_scenario_files",
    "is_av2_log_dir",
    "is_av2_scenario_dir",
    "quat_to_rotation",
    "read_av2_log",
    "read_av2_map",
    "read_av2_scenario",
]

#: Report keys.
AV2_SCENARIO_SOURCE = "av2"
AV2_LOG_SOURCE = "av2-log"

SCENARIO_COLUMNS = (
    "observed",
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
    "focal_track_id",
    "city",
)
ANNOTATION_COLUMNS = (
    "timestamp_ns",
    "track_uuid",
    "category",
    "length_m",
    "width_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "tx_m",
    "ty_m",
    "tz_m",
)
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")

#: Forecasting object types -> common types.
SCENARIO_TYPE_MAP = {
    "vehicle": "VEHICLE",
    "bus": "VEHICLE",
    "pedestrian": "PEDESTRIAN",
    "cyclist": "CYCLIST",
    "motorcyclist": "CYCLIST",
}

#: Sensor-dataset cuboid categories -> common types (anything else: OTHER).
LOG_CATEGORY_MAP = {
    **{
        c: "VEHICLE"
        for c in (
            "REGULAR_VEHICLE",
            "LARGE_VEHICLE",
            "BUS",
            "SCHOOL_BUS",
            "ARTICULATED_BUS",
            "BOX_TRUCK",
            "TRUCK",
            "TRUCK_CAB",
            "VEHICULAR_TRAILER",
            "MOTORCYCLE",
            "RAILED_VEHICLE",
            "EGO_VEHICLE",
        )
    },
    "PEDESTRIAN": "PEDESTRIAN",
    **{c: "CYCLIST" for c in ("BICYCLIST", "MOTORCYCLIST", "WHEELED_RIDER", "BICYCLE")},
}

#: Nominal (length, width) in metres used for AV2 forecasting tracks, which carry no sizes.
NOMINAL_SIZE = {
    "vehicle": (4.5, 2.0),
    "bus": (12.0, 2.6),
    "pedestrian": (0.6, 0.6),
    "cyclist": (1.8, 0.7),
    "motorcyclist": (2.0, 0.8),
}
_NOMINAL_OTHER = (1.0, 1.0)

#: (length, width) of the AV2 ego vehicle, as given by the logs that annotate it.
EGO_SIZE = (4.877, 2.0)

_SWEEP_PERIOD_NS = 100_000_000
_POSE_TOLERANCE_NS = 10_000_000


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


# --------------------------------------------------------------------------------------------
# maps


def _xyz_list(value: Any, path: Path, name: str) -> FloatArray:
    if not isinstance(value, list) or not value:
        raise DataFormatError(path, name, "a non-empty list of {x, y, z} points", repr(value)[:60])
    try:
        return np.asarray([[float(p["x"]), float(p["y"])] for p in value], dtype=np.float64)
    except (TypeError, KeyError, ValueError) as exc:
        raise DataFormatError(path, name, "points with 'x' and 'y'", repr(value[0])[:60]) from exc


def _load_map_json(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            obj = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataFormatError(path, "<file>", "valid JSON", f"{type(exc).__name__}: {exc}") from exc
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


def read_av2_map(
    path: str | os.PathLike[str],
    options: Av2MapOptions | None = None,
    backend: Literal["auto", "av2", "plain"] = "auto",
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
        ``centerlines_derived`` (number derived from boundaries) and ``num_drivable_polygons``.

    Raises:
        DataFormatError: no or empty ``drivable_areas``, missing ``lane_segments``, malformed
            points; naming the file and field.
    """
    p = Path(path)
    opts = options or Av2MapOptions()
    raw = _load_map_json(p)
    use_av2 = backend == "av2" or (backend == "auto" and _have_av2())

    da_polys: list[FloatArray] = []
    # lane id -> (type, is_intersection, left, right, left mark, right mark)
    lanes: list[tuple[str, str, bool, FloatArray, FloatArray, str, str]] = []
    crossings: list[FloatArray] = []
    if use_av2:
        from av2.map.map_api import ArgoverseStaticMap

        try:
            avm = ArgoverseStaticMap.from_json(p)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise DataFormatError(
                p, "<file>", "an av2 map", f"{type(exc).__name__}: {exc}"
            ) from exc
        da_polys = [
            np.asarray(d.xyz[:, :2], dtype=np.float64) for d in avm.vector_drivable_areas.values()
        ]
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
        for pc in avm.vector_pedestrian_crossings.values():
            crossings.append(np.asarray(pc.polygon[:, :2], dtype=np.float64))
    else:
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

    json_centerlines: dict[str, Any] = {}
    for key, ls in raw["lane_segments"].items():
        if isinstance(ls, Mapping) and ls.get("centerline"):
            json_centerlines[str(ls.get("id", key))] = ls["centerline"]

    rings = polygons_to_rings(da_polys)
    centerlines: list[FloatArray] = []
    connector: list[bool] = []
    lines: list[FloatArray] = []
    line_types: list[str] = []
    seen_lines: set[tuple[float, ...]] = set()
    used: Counter[str] = Counter()
    ignored: Counter[str] = Counter()
    derived = 0
    for lid, ltype, is_int, left, right, lmark, rmark in lanes:
        for xy, mark in ((left, lmark), (right, rmark)):
            if mark in ("NONE", "UNKNOWN"):
                continue
            xy = drop_repeated_points(xy)
            key = _boundary_key(xy)
            if len(xy) >= 2 and key not in seen_lines:
                seen_lines.add(key)
                lines.append(xy)
                line_types.append(mark)
        if ltype not in opts.lane_types:
            ignored[f"{ltype} lane"] += 1
            continue
        if opts.prefer_json_centerline and lid in json_centerlines:
            xy = _xyz_list(json_centerlines[lid], p, f"lane_segments['{lid}'].centerline")
        else:
            xy = midpoint_centerline(left, right, spacing=opts.centerline_spacing)
            derived += 1
        cl = centerline_with_yaw(xy)
        if cl is None:
            ignored["degenerate lane"] += 1
            continue
        centerlines.append(cl)
        connector.append(is_int)
        used["connector" if is_int else "lane"] += 1
    cws = [r for r in (open_ring(c) for c in crossings) if r is not None]
    used["crosswalk"] = len(cws)
    used["road_line"] = len(lines)
    md = MapData(
        drivable_rings=rings,
        centerlines=tuple(centerlines),
        centerline_is_connector=np.asarray(connector, dtype=bool),
        road_edges=(),
        road_lines=tuple(lines),
        road_line_types=tuple(line_types),
        crosswalks=tuple(cws),
    )
    info = {
        "map_path": str(p),
        "map_backend": "av2" if use_av2 else "plain",
        "map_feature_counts": dict(used),
        "ignored_map_features": dict(ignored),
        "centerlines_derived": derived,
        "num_drivable_polygons": len(da_polys),
        "drivable_area_source": "av2-drivable-areas-unioned",
    }
    return md, info


def _have_av2() -> bool:
    try:
        import av2.map.map_api  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------------------------
# forecasting scenarios


def is_av2_scenario_dir(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a directory holding a ``scenario_*.parquet``."""
    p = Path(path)
    return p.is_dir() and any(p.glob("scenario_*.parquet"))


def find_scenario_files(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The parquet and map JSON of an AV2 forecasting scenario.

    Args:
        path: the scenario directory, or its ``scenario_*.parquet``.

    Returns:
        ``(parquet, map_json)``.

    Raises:
        FileNotFoundError: if either is missing or ambiguous.
    """
    p = Path(path)
    if p.is_file():
        parquet, d = p, p.parent
    else:
        found = sorted(p.glob("scenario_*.parquet"))
        if len(found) != 1:
            raise FileNotFoundError(f"{p}: expected one scenario_*.parquet, found {len(found)}")
        parquet, d = found[0], p
    sid = parquet.stem.removeprefix("scenario_")
    exact = d / f"log_map_archive_{sid}.json"
    maps = [exact] if exact.is_file() else sorted(d.glob("log_map_archive_*.json"))
    if len(maps) != 1:
        raise FileNotFoundError(f"{d}: expected one log_map_archive_*.json, found {len(maps)}")
    return parquet, maps[0]


def _check_columns(path: Path, schema: pa.Schema, required: Iterable[str]) -> None:
    names = set(schema.names)
    for col in required:
        if col not in names:
            raise DataFormatError(path, col, "the column to be present", "it missing")


def _read_parquet(path: Path) -> pa.Table:
    try:
        schema = pq.read_schema(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataFormatError(
            path, "<file>", "a parquet file", f"{type(exc).__name__}: {exc}"
        ) from exc
    _check_columns(path, schema, SCENARIO_COLUMNS)
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataFormatError(
            path, "<file>", "a parquet file", f"{type(exc).__name__}: {exc}"
        ) from exc


def _scenario_rows_plain(table: pa.Table) -> dict[str, Any]:
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in SCENARIO_COLUMNS}
    return cols


def _scenario_rows_av2(path: Path) -> dict[str, Any]:
    from av2.datasets.motion_forecasting.scenario_serialization import (
        load_argoverse_scenario_parquet,
    )

    sc = load_argoverse_scenario_parquet(path)
    rows: dict[str, list[Any]] = {
        c: [] for c in ("track_id", "object_type", "object_category", "timestep", "observed")
    }
    for c in ("position_x", "position_y", "heading", "velocity_x", "velocity_y"):
        rows[c] = []
    for tr in sc.tracks:
        for st in tr.object_states:
            rows["track_id"].append(tr.track_id)
            rows["object_type"].append(tr.object_type.value)
            rows["object_category"].append(tr.category.value)
            rows["timestep"].append(st.timestep)
            rows["observed"].append(st.observed)
            rows["position_x"].append(st.position[0])
            rows["position_y"].append(st.position[1])
            rows["heading"].append(st.heading)
            rows["velocity_x"].append(st.velocity[0])
            rows["velocity_y"].append(st.velocity[1])
    out: dict[str, Any] = {k: np.asarray(v) for k, v in rows.items()}
    out["scenario_id"] = np.asarray([sc.scenario_id])
    out["focal_track_id"] = np.asarray([sc.focal_track_id])
    out["city"] = np.asarray([sc.city_name])
    out["_timestamps_ns"] = np.asarray(sc.timestamps_ns, dtype=np.float64)
    return out


def read_av2_scenario(
    path: str | os.PathLike[str],
    map_options: Av2MapOptions | None = None,
    backend: Literal["auto", "av2", "plain"] = "auto",
) -> Scene:
    """Read an Argoverse 2 motion-forecasting scenario with its map.

    Args:
        path: the scenario directory or its ``scenario_*.parquet`` (the map JSON is looked up in
            the same directory).
        map_options: map conversion options.
        backend: ``"av2"`` reads through the ``av2`` package
            (``scenario_serialization.load_argoverse_scenario_parquet`` and
            ``ArgoverseStaticMap.from_json``); ``"plain"`` reads the parquet with pyarrow and the
            JSON directly; ``"auto"`` uses av2 when installed. Both give the same scene.

    Returns:
        The scene: ``source="av2"``, ``current_index`` = last observed step (49), targets = focal
        then scored tracks, ``sdc_index`` = the ``"AV"`` track.

    Raises:
        FileNotFoundError: missing parquet or map.
        DataFormatError: a missing parquet column (named), a corrupt file, or a bad map.
    """
    parquet, map_path = find_scenario_files(path)
    table = _read_parquet(parquet)  # validates columns in both backends
    if table.num_rows == 0:
        raise DataFormatError(parquet, "<rows>", "at least one row", "an empty table")
    use_av2 = backend == "av2" or (backend == "auto" and _have_av2())
    meta = {
        c: table.column(c)[0].as_py()
        for c in ("start_timestamp", "end_timestamp", "num_timestamps")
    }
    num_t = int(meta["num_timestamps"])
    if use_av2:
        rows = _scenario_rows_av2(parquet)
        ts_ns = rows.pop("_timestamps_ns")
    else:
        rows = _scenario_rows_plain(table)
        ts_ns = np.linspace(meta["start_timestamp"], meta["end_timestamp"], num_t)
    timestamps = (ts_ns - ts_ns[0]) / 1e9

    track_ids = rows["track_id"].astype(str)
    steps = rows["timestep"].astype(np.int64)
    if steps.min() < 0 or steps.max() >= num_t:
        raise DataFormatError(
            parquet, "timestep", f"values in [0, {num_t})", f"[{steps.min()}, {steps.max()}]"
        )
    ids = sorted(set(track_ids.tolist()))
    index_of = {t: i for i, t in enumerate(ids)}
    ti = np.asarray([index_of[t] for t in track_ids], dtype=np.int64)
    if len(np.unique(ti * num_t + steps)) != len(ti):
        raise DataFormatError(parquet, "timestep", "one row per track and step", "duplicates")
    a = len(ids)
    pos = np.zeros((a, num_t, 2))
    head = np.zeros((a, num_t))
    vel = np.zeros((a, num_t, 2))
    valid = np.zeros((a, num_t), dtype=bool)
    pos[ti, steps, 0] = rows["position_x"].astype(np.float64)
    pos[ti, steps, 1] = rows["position_y"].astype(np.float64)
    head[ti, steps] = rows["heading"].astype(np.float64)
    vel[ti, steps, 0] = rows["velocity_x"].astype(np.float64)
    vel[ti, steps, 1] = rows["velocity_y"].astype(np.float64)
    valid[ti, steps] = True
    finite = np.isfinite(pos).all(-1) & np.isfinite(head) & np.isfinite(vel).all(-1)
    nan_steps = int((valid & ~finite).sum())
    valid &= finite
    pos[~valid] = 0.0
    head[~valid] = 0.0
    vel[~valid] = 0.0
    head = np.where(valid, wrap_angle(head), 0.0)

    raw_type = [""] * a
    category = np.zeros(a, dtype=np.int64)
    for t, ty, cat in zip(
        track_ids, rows["object_type"].astype(str), rows["object_category"], strict=True
    ):
        raw_type[index_of[t]] = str(ty)
        category[index_of[t]] = max(category[index_of[t]], int(cat))
    size = np.zeros((a, num_t, 2))
    for i, ty in enumerate(raw_type):
        size[i, valid[i]] = NOMINAL_SIZE.get(ty, _NOMINAL_OTHER)

    focal = str(rows["focal_track_id"][0])
    if focal not in index_of:
        raise DataFormatError(parquet, "focal_track_id", "the id of a track", repr(focal))
    targets = [index_of[focal]] + [
        i for i in np.flatnonzero(category == 2).tolist() if i != index_of[focal]
    ]
    observed = rows["observed"].astype(bool)
    current = int(steps[observed].max()) if observed.any() else None

    map_data, map_info = read_av2_map(map_path, map_options, backend=backend)
    tracks = Tracks(
        ids=tuple(ids),
        object_type=tuple(SCENARIO_TYPE_MAP.get(t, "OTHER") for t in raw_type),
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=valid,
    )
    return Scene(
        scenario_id=str(rows["scenario_id"][0]),
        source="av2",
        map_name=str(rows["city"][0]),
        timestamps=np.asarray(timestamps, dtype=np.float64),
        tracks=tracks,
        map=map_data,
        target_indices=np.asarray(targets, dtype=np.int64),
        current_index=current,
        sdc_index=index_of.get("AV"),
        attributes={
            "format": AV2_SCENARIO_SOURCE,
            "path": str(parquet),
            "backend": "av2" if use_av2 else "plain",
            "raw_object_types": tuple(raw_type),
            "track_category": category,
            "size_is_nominal": True,
            "repairs": {"nan_state": nan_steps} if nan_steps else {},
            **map_info,
        },
    )


# --------------------------------------------------------------------------------------------
# sensor logs


def is_av2_log_dir(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a directory holding ``city_SE3_egovehicle.feather``."""
    p = Path(path)
    return p.is_dir() and (p / "city_SE3_egovehicle.feather").is_file()


def find_log_files(path: str | os.PathLike[str]) -> tuple[Path, Path, Path]:
    """The annotation, pose and map files of an AV2 sensor log directory.

    Args:
        path: the log directory.

    Returns:
        ``(annotations, poses, map_json)``; ``annotations.feather`` is preferred, otherwise the
        single ``annotations*.feather``.

    Raises:
        FileNotFoundError: if a file is missing or ambiguous.
    """
    d = Path(path)
    poses = d / "city_SE3_egovehicle.feather"
    if not poses.is_file():
        raise FileNotFoundError(f"{d}: no city_SE3_egovehicle.feather")
    ann = d / "annotations.feather"
    if not ann.is_file():
        found = sorted(d.glob("annotations*.feather"))
        if len(found) != 1:
            raise FileNotFoundError(f"{d}: expected one annotations*.feather, found {len(found)}")
        ann = found[0]
    maps = sorted((d / "map").glob("log_map_archive_*.json")) or sorted(
        d.glob("log_map_archive_*.json")
    )
    if len(maps) != 1:
        raise FileNotFoundError(f"{d}: expected one map/log_map_archive_*.json, found {len(maps)}")
    return ann, poses, maps[0]


def _read_feather(path: Path, required: Sequence[str]) -> dict[str, Any]:
    try:
        table = feather.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataFormatError(
            path, "<file>", "a feather file", f"{type(exc).__name__}: {exc}"
        ) from exc
    _check_columns(path, table.schema, required)
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.schema.names}


def quat_to_rotation(qw: FloatArray, qx: FloatArray, qy: FloatArray, qz: FloatArray) -> FloatArray:
    """Rotation matrices of unit quaternions (scalar first, normalised here).

    Args:
        qw: ``(N,)`` scalar parts.
        qx: ``(N,)`` x parts.
        qy: ``(N,)`` y parts.
        qz: ``(N,)`` z parts.

    Returns:
        ``(N, 3, 3)`` rotation matrices.
    """
    q = np.stack([qw, qx, qy, qz], axis=-1).astype(np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _finite_difference_velocity(pos: FloatArray, valid: BoolArray, t: FloatArray) -> FloatArray:
    """Velocity per track and step; ``t`` (T,) seconds, steps with no valid neighbour get 0."""
    a, n, _ = pos.shape
    vel = np.zeros_like(pos)
    if n < 2:
        return vel
    dt = np.diff(t)
    fwd = (pos[:, 1:] - pos[:, :-1]) / dt[None, :, None]  # between k and k+1
    ok = valid[:, 1:] & valid[:, :-1]
    has_prev = np.zeros((a, n), dtype=bool)
    has_next = np.zeros((a, n), dtype=bool)
    has_prev[:, 1:] = ok
    has_next[:, :-1] = ok
    prev = np.zeros_like(pos)
    nxt = np.zeros_like(pos)
    prev[:, 1:] = fwd
    nxt[:, :-1] = fwd
    both = has_prev & has_next
    vel[both] = 0.5 * (prev[both] + nxt[both])
    only_p = has_prev & ~has_next
    only_n = has_next & ~has_prev
    vel[only_p] = prev[only_p]
    vel[only_n] = nxt[only_n]
    return vel


def read_av2_log(
    path: str | os.PathLike[str],
    map_options: Av2MapOptions | None = None,
    backend: Literal["auto", "av2", "plain"] = "auto",
) -> Scene:
    """Read an annotated Argoverse 2 sensor log into a city-frame scene.

    See the module docs for the frame conversion, time grid, ego track and velocity rules.

    Args:
        path: the log directory.
        map_options: map conversion options.
        backend: map backend, see :func:`read_av2_map`.

    Returns:
        The scene: ``source="av2"``, no targets, ``current_index=None``, ``sdc_index`` = the
        ego track. ``attributes`` has ``timestamp_ns`` (actual sweep time per step, -1 where the
        log has no sweep), ``raw_object_types``, ``ego_from_annotations`` and the map info.

    Raises:
        FileNotFoundError: missing files.
        DataFormatError: missing columns, corrupt feather, sweep timestamps that do not fit a
            10 Hz grid, annotation timestamps without an ego pose, or a bad map (e.g. no
            ``drivable_areas``).
    """
    ann_path, pose_path, map_path = find_log_files(path)
    ann = _read_feather(ann_path, ANNOTATION_COLUMNS)
    poses = _read_feather(pose_path, POSE_COLUMNS)

    sweep_ns = np.unique(ann["timestamp_ns"].astype(np.int64))
    if len(sweep_ns) == 0:
        raise DataFormatError(ann_path, "timestamp_ns", "at least one annotated sweep", "none")
    grid = np.rint((sweep_ns - sweep_ns[0]) / _SWEEP_PERIOD_NS).astype(np.int64)
    if len(np.unique(grid)) != len(grid):
        raise DataFormatError(
            ann_path,
            "timestamp_ns",
            "sweeps at most one per 0.1 s period",
            "two sweeps in one period",
        )
    num_t = int(grid[-1]) + 1
    step_ns = np.full(num_t, -1, dtype=np.int64)
    step_ns[grid] = sweep_ns

    # ego pose per sweep: exact timestamp match, else the nearest pose within tolerance
    pts = poses["timestamp_ns"].astype(np.int64)
    order = np.argsort(pts)
    pts = pts[order]
    j = np.clip(np.searchsorted(pts, sweep_ns), 0, len(pts) - 1)
    jm = np.clip(j - 1, 0, len(pts) - 1)
    pick = np.where(np.abs(pts[jm] - sweep_ns) < np.abs(pts[j] - sweep_ns), jm, j)
    gap = np.abs(pts[pick] - sweep_ns)
    if (gap > _POSE_TOLERANCE_NS).any():
        k = int(np.flatnonzero(gap > _POSE_TOLERANCE_NS)[0])
        raise DataFormatError(
            pose_path,
            "timestamp_ns",
            f"a pose within 10 ms of sweep {sweep_ns[k]}",
            f"{gap[k]} ns away",
        )
    inexact = int((gap > 0).sum())
    pi = order[pick]
    r_pose = quat_to_rotation(poses["qw"][pi], poses["qx"][pi], poses["qy"][pi], poses["qz"][pi])
    t_pose = np.stack([poses["tx_m"][pi], poses["ty_m"][pi], poses["tz_m"][pi]], axis=-1).astype(
        np.float64
    )

    sweep_of = {int(s): k for k, s in enumerate(sweep_ns)}
    row_sweep = np.asarray([sweep_of[int(s)] for s in ann["timestamp_ns"]], dtype=np.int64)
    row_step = grid[row_sweep]
    uuids = ann["track_uuid"].astype(str)
    cats = ann["category"].astype(str)
    # track order: by first appearance, then id
    first: dict[str, tuple[int, str]] = {}
    for u, s in zip(uuids.tolist(), row_step.tolist(), strict=True):
        if u not in first or s < first[u][0]:
            first[u] = (s, u)
    ids = sorted(first, key=lambda u: first[u])
    ego_ids = sorted({u for u, c in zip(uuids, cats, strict=True) if c == "EGO_VEHICLE"})
    if len(ego_ids) > 1:
        raise DataFormatError(
            ann_path, "category", "at most one EGO_VEHICLE track", f"{len(ego_ids)}"
        )
    add_ego = not ego_ids
    if add_ego:
        ids = ["ego", *ids]
    index_of = {u: i for i, u in enumerate(ids)}
    a = len(ids)
    pos = np.zeros((a, num_t, 2))
    head = np.zeros((a, num_t))
    size = np.zeros((a, num_t, 2))
    valid = np.zeros((a, num_t), dtype=bool)

    ti = np.asarray([index_of[u] for u in uuids], dtype=np.int64)
    if len(np.unique(ti * num_t + row_step)) != len(ti):
        raise DataFormatError(
            ann_path, "track_uuid", "one cuboid per track and sweep", "duplicates"
        )
    r_box = quat_to_rotation(ann["qw"], ann["qx"], ann["qy"], ann["qz"])
    t_box = np.stack([ann["tx_m"], ann["ty_m"], ann["tz_m"]], axis=-1).astype(np.float64)
    rp = r_pose[row_sweep]
    city_t = np.einsum("nij,nj->ni", rp, t_box) + t_pose[row_sweep]
    city_r = np.einsum("nij,njk->nik", rp, r_box)
    pos[ti, row_step] = city_t[:, :2]
    head[ti, row_step] = np.arctan2(city_r[:, 1, 0], city_r[:, 0, 0])
    size[ti, row_step, 0] = ann["length_m"].astype(np.float64)
    size[ti, row_step, 1] = ann["width_m"].astype(np.float64)
    valid[ti, row_step] = True
    if add_ego:
        pos[0, grid] = t_pose[:, :2]
        head[0, grid] = np.arctan2(r_pose[:, 1, 0], r_pose[:, 0, 0])
        size[0, grid] = EGO_SIZE
        valid[0, grid] = True
    finite = np.isfinite(pos).all(-1) & np.isfinite(head)
    nan_steps = int((valid & ~finite).sum())
    valid &= finite
    pos[~valid] = 0.0
    head = np.where(valid, wrap_angle(head), 0.0)

    t_sec = np.where(step_ns >= 0, (step_ns - sweep_ns[0]) / 1e9, np.arange(num_t) * 0.1)
    vel = _finite_difference_velocity(pos, valid, t_sec)

    raw_type = ["EGO_VEHICLE"] * a
    for u, c in zip(uuids.tolist(), cats.tolist(), strict=True):
        raw_type[index_of[u]] = c
    map_data, map_info = read_av2_map(map_path, map_options, backend=backend)
    log_id = Path(path).name
    city = map_path.stem.split("____")[-1].split("_city_")[0] if "____" in map_path.stem else ""
    sdc = 0 if add_ego else index_of[ego_ids[0]]
    repairs: dict[str, int] = {}
    if nan_steps:
        repairs["nan_state"] = nan_steps
    if inexact:
        repairs["pose_nearest_timestamp"] = inexact
    return Scene(
        scenario_id=log_id,
        source="av2",
        map_name=city,
        timestamps=np.arange(num_t, dtype=np.float64) * 0.1,
        tracks=Tracks(
            ids=tuple(ids),
            object_type=tuple(LOG_CATEGORY_MAP.get(c, "OTHER") for c in raw_type),
            position=pos,
            heading=head,
            velocity=vel,
            size=size,
            valid=valid,
        ),
        map=map_data,
        target_indices=np.zeros(0, dtype=np.int64),
        current_index=None,
        sdc_index=sdc,
        attributes={
            "format": AV2_LOG_SOURCE,
            "path": str(Path(path)),
            "annotations_path": str(ann_path),
            "timestamp_ns": step_ns,
            "raw_object_types": tuple(raw_type),
            "ego_from_annotations": not add_ego,
            "repairs": repairs,
            **map_info,
        },
    )
