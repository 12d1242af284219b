"""Reader for ScenarioNet "scenario description" pickles.

ScenarioNet (the format the UniTraj framework ingests, and what its converters produce for
nuScenes, Waymo, Argoverse 2, ...) stores one scenario per pickle: a plain ``dict`` with numpy
arrays. A converted dataset is a directory holding ``dataset_summary.pkl`` (file name ->
metadata) and ``dataset_mapping.pkl`` (file name -> sub-folder, relative to the directory),
usually with the scenario files in worker sub-folders.

What is read (``scenario`` is the unpickled dict)::

    scenario["id"], ["length"], ["version"]
    scenario["metadata"]: "dataset", "map", "sdc_id", "ts" (or "sample_rate"),
                          "tracks_to_predict" {id: {"track_index", "track_id", ...}},
                          "current_time_index" (optional)
    scenario["tracks"][id]: "type", "state": position (T, 2|3), heading (T,), velocity (T, 2),
                          valid (T,), length / width (T,) or (T, 1)
    scenario["map_features"][id]: "type", "polyline" or "polygon"

How the map is built:

- drivable area: the features whose id starts with ``boundary_`` are closed rings whose even-odd
  fill is the drivable area (this is how the nuScenes prediction samples carry it). They are
  used when ``use_boundary_rings`` allows (see :class:`ScenarioNetOptions`), or replaced by
  rings supplied by the caller.
- road edges: ``ROAD_EDGE_*`` features with a ``polyline`` (Waymo-style sources, which have no
  drivable polygons; Waymo's ``ROAD_EDGE_BOUNDARY`` and ``ROAD_EDGE_MEDIAN``). Their
  orientation (road on the left) is fixed here, at conversion time, by one rule
  (:func:`road_edge_orientation_rule`): sources in :data:`SOURCE_ORIENTED_DATASETS` (Waymo,
  whose road edges are stored with the road on their left, the convention of Waymo's own
  offroad metric) keep the stored orientation; any other source is oriented by
  :func:`~ontrack.data.readers._geometry.orient_road_edges` (the nearest lane-centreline point
  to each edge segment must lie on the segment's left; a length-weighted majority vote decides,
  per polyline, whether to reverse it). On the Waymo sample scenarios the stored orientation
  puts every valid future point of every vehicle target on the road side and the reverse puts
  none there; the vote, on the stored polylines, would reverse 2 of 147, one of them (feature
  142) the middle piece of a chain of three that meet head to tail, so there the vote and not
  the source is wrong (on the joined chains it reverses 1 of 88, by a 0.52 majority, with no
  vehicle within 10 m to tell). Before either, polylines that continue each other head to
  tail are joined into one (:func:`~ontrack.data.readers._geometry.join_polyline_chains`;
  count in ``scene.attributes["road_edges_joined"]``), so that a joint is an ordinary vertex
  of the signed distance and not two free ends. ``ROAD_EDGE_*`` features that only have a
  ``polygon`` (nuScenes sidewalks) are not edges; they are kept in
  ``scene.attributes["sidewalk_polygons"]``.
- centrelines: ``LANE_SURFACE_STREET`` and ``LANE_FREEWAY`` polylines; yaw is recomputed from
  the xy geometry (a third column is never trusted as yaw: it is elevation for Waymo and a stored
  heading for nuScenes). ``LANE_SURFACE_UNSTRUCTURE`` (nuScenes lane connectors) are centrelines
  with ``centerline_is_connector=True``.
- road lines: other ``ROAD_LINE_*`` polylines; crosswalks: ``CROSSWALK`` polygons.
- model-input-only features (``MapData.other_polylines``, never used by the losses): bike
  lanes (``LANE_BIKE_LANE`` polylines), driveways (``DRIVEWAY`` polygons, closed) and stop
  signs (``STOP_SIGN`` positions, one point each).
- anything else (speed bumps, ...) is counted in ``scene.attributes["ignored_map_features"]``.

Security note: pickles can execute code when loaded. By default this reader unpickles with an
allow-list (plain Python containers and numpy arrays only) and reports anything else as a
:class:`~ontrack.data.errors.DataFormatError`; pass ``trusted=True`` to lift it.
"""

from __future__ import annotations

import io
import os
import pickle
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._geometry import (
    EdgeOrientation,
    centerline_with_yaw,
    drop_repeated_points,
    join_polyline_chains,
    open_ring,
    orient_road_edges,
    wrap_angle,
)
from ontrack.data.readers.report import ReadReport
from ontrack.data.scene import OBJECT_TYPES, FloatArray, MapData, Scene, Tracks

__all__ = [
    "SOURCE_NAME",
    "SOURCE_ORIENTED_DATASETS",
    "ScenarioNetIndex",
    "ScenarioNetOptions",
    "convert_scenarionet_scenario",
    "discover_scenarionet_dirs",
    "index_scenarionet_dir",
    "is_scenarionet_dir",
    "iter_scenarionet_dir",
    "load_scenarionet_pickle",
    "read_scenarionet_pickle",
    "road_edge_orientation_rule",
    "with_drivable_rings",
]

#: Key of this format in a :class:`~ontrack.data.readers.report.ReadReport`.
SOURCE_NAME = "scenarionet"

SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"
INDEX_FILES = (SUMMARY_FILE, MAPPING_FILE)

CENTERLINE_TYPES = frozenset({"LANE_SURFACE_STREET", "LANE_FREEWAY"})
CONNECTOR_TYPES = frozenset({"LANE_SURFACE_UNSTRUCTURE"})
CROSSWALK_TYPES = frozenset({"CROSSWALK"})
OTHER_POLYLINE_TYPES = frozenset({"LANE_BIKE_LANE"})
OTHER_POLYGON_TYPES = frozenset({"DRIVEWAY"})
OTHER_POINT_TYPES = frozenset({"STOP_SIGN"})

#: ``metadata.dataset`` values whose ``ROAD_EDGE_*`` polylines are stored road-on-left and are
#: kept as they are (see the module docs for the measurement behind it).
SOURCE_ORIENTED_DATASETS = frozenset({"waymo"})

_OBJECT_TYPE_MAP = {t: t for t in OBJECT_TYPES}

# Allow-list for the safe unpickler: everything the converters are known to emit.
_SAFE_GLOBALS = frozenset(
    {
        ("builtins", n)
        for n in (
            "dict",
            "list",
            "tuple",
            "set",
            "frozenset",
            "int",
            "float",
            "complex",
            "str",
            "bytes",
            "bytearray",
            "bool",
            "slice",
            "range",
        )
    }
    | {("collections", n) for n in ("defaultdict", "OrderedDict", "Counter", "deque")}
    | {
        (m, n)
        for m in ("numpy.core.multiarray", "numpy._core.multiarray")
        for n in ("_reconstruct", "scalar")
    }
    | {(m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")}
    | {("numpy", "ndarray"), ("numpy", "dtype")}
)


@dataclass(frozen=True)
class ScenarioNetOptions:
    """How to convert ScenarioNet scenarios.

    Attributes:
        use_boundary_rings: use the ``boundary_*`` features as the drivable area. ``None``
            (default) decides per file: yes, unless the file comes from the older nuScenes
            converter (signature: ``metadata.dataset == "nuscenes"`` and lane features of type
            ``LANE_SURFACE_STREET`` that carry ``speed_limit_kmh`` but no ``polygon``), whose rings
            were built from road segments and blocks and do not follow the drivable-area layer.
        drivable_rings: rings supplied by the caller (same frame as the scenario); when given
            they replace any ``boundary_*`` rings.
        legacy_connectors: mark ``LANE_SURFACE_STREET`` features with ``speed_limit_kmh`` and no
            ``polygon`` as intersection connectors. ``None`` (default) enables it exactly when the
            older-nuScenes-converter signature is seen: that converter labelled nuScenes lane
            connectors as ``LANE_SURFACE_STREET`` and gave only them a speed limit (checked on
            the sample data by matching map tokens against the newer converter's
            ``LANE_SURFACE_UNSTRUCTURE`` features).
        future_steps: number of future steps after the current one, used to set
            ``current_index = length - 1 - future_steps`` when the file has no
            ``metadata.current_time_index``. ``None``: 60 for nuScenes files that have
            ``tracks_to_predict`` (the prediction challenge's 6 s at 10 Hz), otherwise no current
            index.
        nan_policy: what to do with a non-finite position, heading or velocity at a step marked
            valid: ``"invalidate"`` marks the step invalid and counts it in
            ``scene.attributes["repairs"]``; ``"raise"`` raises :class:`DataFormatError`.
        orient_road_edges: how ``ROAD_EDGE_*`` polylines get the road on their left:
            ``None`` (default) decides per file with :func:`road_edge_orientation_rule`;
            ``True`` always applies the nearest-lane vote; ``False`` keeps the stored
            orientation.
        road_edge_search_radius: metres within which a centreline point must lie to orient an
            edge.
        trusted: unpickle without the allow-list.
        source: ``Scene.source`` to set; ``None`` uses ``metadata.dataset``.
    """

    use_boundary_rings: bool | None = None
    drivable_rings: tuple[FloatArray, ...] | None = None
    legacy_connectors: bool | None = None
    future_steps: int | None = None
    nan_policy: Literal["invalidate", "raise"] = "invalidate"
    orient_road_edges: bool | None = None
    road_edge_search_radius: float = 30.0
    trusted: bool = False
    source: str | None = None


class _SafeUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, path: Path) -> None:
        super().__init__(file)
        self._path = path

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _SAFE_GLOBALS:
            raise DataFormatError(
                self._path,
                "<file>",
                "only plain containers and numpy arrays (pass trusted=True to allow more)",
                f"a pickled object of class {module}.{name}",
            )
        return super().find_class(module, name)


def _load_pickle(path: Path, trusted: bool) -> Any:
    try:
        with path.open("rb") as f:
            if trusted:
                return pickle.load(f)
            return _SafeUnpickler(f, path).load()
    except DataFormatError:
        raise
    except FileNotFoundError:
        raise
    except Exception as exc:  # truncated, corrupt, or not a pickle at all
        raise DataFormatError(
            path, "<file>", "a readable pickle", f"{type(exc).__name__}: {exc}"
        ) from exc


def load_scenarionet_pickle(path: str | os.PathLike[str], trusted: bool = False) -> dict[str, Any]:
    """Unpickle one ScenarioNet scenario file (no conversion).

    Args:
        path: the ``.pkl`` file.
        trusted: unpickle without the allow-list (see module docs).

    Returns:
        The raw scenario dict.

    Raises:
        FileNotFoundError: if the file does not exist.
        DataFormatError: if the file is truncated/corrupt, or is not a dict.
    """
    p = Path(path)
    raw = _load_pickle(p, trusted)
    if not isinstance(raw, dict):
        raise DataFormatError(p, "<root>", "a dict", type(raw).__name__)
    return raw


def _get(d: Mapping[str, Any], key: str, path: Path, where: str) -> Any:
    if not isinstance(d, Mapping):
        raise DataFormatError(path, where, "a dict", type(d).__name__)
    if key not in d:
        name = f"{where}.{key}" if where else key
        raise DataFormatError(path, name, "the key to be present", "it missing")
    return d[key]


def _array(
    value: Any, path: Path, name: str, shapes: Sequence[tuple[int | None, ...]]
) -> FloatArray:
    """Float array check: one of ``shapes`` (None = any size on that axis)."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataFormatError(path, name, "a numeric array", f"{type(value).__name__}") from exc
    for shape in shapes:
        if a.ndim == len(shape) and all(
            s is None or s == n for s, n in zip(shape, a.shape, strict=True)
        ):
            return a
    want = " or ".join(str(tuple("N" if s is None else s for s in sh)) for sh in shapes)
    raise DataFormatError(path, name, f"shape {want}", f"shape {a.shape}")


def _per_step(value: Any, path: Path, name: str, length: int) -> FloatArray:
    a = _array(value, path, name, [(length,), (length, 1)])
    return a.reshape(length)


def _legacy_nuscenes(raw: Mapping[str, Any]) -> bool:
    meta = raw.get("metadata", {})
    if not isinstance(meta, Mapping) or meta.get("dataset") != "nuscenes":
        return False
    feats = raw.get("map_features", {})
    if not isinstance(feats, Mapping):
        return False
    return any(
        isinstance(f, Mapping)
        and f.get("type") == "LANE_SURFACE_STREET"
        and "speed_limit_kmh" in f
        and "polygon" not in f
        for f in feats.values()
    )


def road_edge_orientation_rule(dataset: str, option: bool | None = None) -> str:
    """The one place that decides how a source's road edges get the road on their left.

    Args:
        dataset: ``metadata.dataset`` of the file.
        option: :attr:`ScenarioNetOptions.orient_road_edges`.

    Returns:
        ``"source"`` (keep the stored orientation: ``option`` is False, or ``option`` is None
        and ``dataset`` is in :data:`SOURCE_ORIENTED_DATASETS`) or ``"nearest lane"``
        (:func:`~ontrack.data.readers._geometry.orient_road_edges`).
    """
    if option is None:
        return "source" if dataset.lower() in SOURCE_ORIENTED_DATASETS else "nearest lane"
    return "nearest lane" if option else "source"


def _convert_tracks(
    raw: Mapping[str, Any], path: Path, length: int, options: ScenarioNetOptions
) -> tuple[Tracks, tuple[str, ...], Counter[str]]:
    tracks_raw = _get(raw, "tracks", path, "")
    if not isinstance(tracks_raw, Mapping):
        raise DataFormatError(path, "tracks", "a dict of tracks", type(tracks_raw).__name__)
    ids = tuple(str(k) for k in tracks_raw)
    n = len(ids)
    pos = np.zeros((n, length, 2))
    head = np.zeros((n, length))
    vel = np.zeros((n, length, 2))
    size = np.zeros((n, length, 2))
    valid = np.zeros((n, length), dtype=bool)
    types: list[str] = []
    raw_types: list[str] = []
    repairs: Counter[str] = Counter()
    for i, (tid, tr) in enumerate(tracks_raw.items()):
        where = f"tracks['{tid}']"
        raw_type = str(_get(tr, "type", path, where))
        raw_types.append(raw_type)
        types.append(_OBJECT_TYPE_MAP.get(raw_type, "OTHER"))
        st = _get(tr, "state", path, where)
        sw = f"{where}.state"
        p = _array(_get(st, "position", path, sw), path, f"{sw}.position", [(length, None)])
        if p.shape[1] not in (2, 3):
            raise DataFormatError(path, f"{sw}.position", f"shape ({length}, 2|3)", str(p.shape))
        h = _per_step(_get(st, "heading", path, sw), path, f"{sw}.heading", length)
        v = _array(_get(st, "velocity", path, sw), path, f"{sw}.velocity", [(length, 2)])
        ok = _per_step(_get(st, "valid", path, sw), path, f"{sw}.valid", length) > 0.5
        sz = np.full((length, 2), np.nan)
        for k, key in enumerate(("length", "width")):
            if key in st:
                sz[:, k] = _per_step(st[key], path, f"{sw}.{key}", length)
            else:
                repairs["missing_size"] += int(ok.sum())
        for name, arr in (("position", p[:, :2]), ("heading", h), ("velocity", v)):
            bad = ok & ~np.isfinite(arr.reshape(length, -1)).all(axis=1)
            if bad.any():
                if options.nan_policy == "raise":
                    step = int(np.flatnonzero(bad)[0])
                    raise DataFormatError(
                        path, f"{sw}.{name}", "finite values at valid steps", f"NaN at step {step}"
                    )
                repairs[f"nan_{name}"] += int(bad.sum())
                ok = ok & ~bad
        pos[i] = np.where(ok[:, None], p[:, :2], 0.0)
        head[i] = np.where(ok, wrap_angle(np.where(ok, h, 0.0)), 0.0)
        vel[i] = np.where(ok[:, None], v, 0.0)
        size[i] = np.where(ok[:, None], sz, 0.0)
        valid[i] = ok
    tracks = Tracks(
        ids=ids,
        object_type=tuple(types),
        position=pos,
        heading=head,
        velocity=vel,
        size=size,
        valid=valid,
    )
    return tracks, tuple(raw_types), repairs


def _polyline(feat: Mapping[str, Any], key: str, path: Path, where: str) -> FloatArray:
    a = _array(_get(feat, key, path, where), path, f"{where}.{key}", [(None, None)])
    if a.shape[1] < 2:
        raise DataFormatError(path, f"{where}.{key}", "shape (N, 2|3)", f"shape {a.shape}")
    return a[:, :2]


def _other_feature(
    feat: Mapping[str, Any], ftype: str, path: Path, where: str
) -> FloatArray | None:
    """A model-input-only feature as a polyline, closed polygon or ``(1, 2)`` point."""
    if ftype in OTHER_POINT_TYPES:
        point = _array(_get(feat, "position", path, where), path, f"{where}.position", [(None,)])
        if len(point) < 2:
            raise DataFormatError(path, f"{where}.position", "shape (2|3,)", f"shape {point.shape}")
        return point[None, :2].copy()
    if ftype in OTHER_POLYGON_TYPES:
        ring = open_ring(_polyline(feat, "polygon", path, where))
        return None if ring is None else np.concatenate([ring, ring[:1]])
    line = drop_repeated_points(_polyline(feat, "polyline", path, where))
    return line if len(line) >= 2 else None


def _convert_map(
    raw: Mapping[str, Any], path: Path, options: ScenarioNetOptions, legacy: bool, dataset: str
) -> tuple[MapData, dict[str, Any]]:
    feats = _get(raw, "map_features", path, "")
    if not isinstance(feats, Mapping):
        raise DataFormatError(path, "map_features", "a dict", type(feats).__name__)
    use_rings = options.use_boundary_rings
    if use_rings is None:
        use_rings = not legacy
    legacy_conn = options.legacy_connectors
    if legacy_conn is None:
        legacy_conn = legacy

    boundary: list[FloatArray] = []
    centerlines: list[FloatArray] = []
    connector: list[bool] = []
    edges: list[FloatArray] = []
    lines: list[FloatArray] = []
    line_types: list[str] = []
    crosswalks: list[FloatArray] = []
    others: list[FloatArray] = []
    other_types: list[str] = []
    sidewalks: list[FloatArray] = []
    used: Counter[str] = Counter()
    ignored: Counter[str] = Counter()
    for fid, feat in feats.items():
        where = f"map_features['{fid}']"
        ftype = str(_get(feat, "type", path, where))
        if str(fid).startswith("boundary_") and "polyline" in feat:
            ring = open_ring(_polyline(feat, "polyline", path, where))
            if ring is None:
                ignored["degenerate_boundary_ring"] += 1
            else:
                boundary.append(ring)
            continue
        if ftype in CENTERLINE_TYPES or ftype in CONNECTOR_TYPES:
            cl = centerline_with_yaw(_polyline(feat, "polyline", path, where))
            if cl is None:
                ignored[f"degenerate_{ftype}"] += 1
                continue
            is_conn = ftype in CONNECTOR_TYPES or (
                legacy_conn and "speed_limit_kmh" in feat and "polygon" not in feat
            )
            centerlines.append(cl)
            connector.append(is_conn)
            used["connector" if is_conn else "lane"] += 1
        elif ftype.startswith("ROAD_EDGE"):
            if "polyline" in feat:
                e = drop_repeated_points(_polyline(feat, "polyline", path, where))
                if len(e) < 2:
                    ignored[f"degenerate_{ftype}"] += 1
                    continue
                edges.append(e)
                used["road_edge"] += 1
            elif "polygon" in feat:
                sidewalks.append(_polyline(feat, "polygon", path, where))
                used["sidewalk_polygon"] += 1
            else:
                raise DataFormatError(path, where, "a 'polyline' or 'polygon'", "neither")
        elif ftype.startswith("ROAD_LINE"):
            ln = drop_repeated_points(_polyline(feat, "polyline", path, where))
            if len(ln) < 2:
                ignored[f"degenerate_{ftype}"] += 1
                continue
            lines.append(ln)
            line_types.append(ftype)
            used["road_line"] += 1
        elif ftype in CROSSWALK_TYPES:
            cw = open_ring(_polyline(feat, "polygon", path, where))
            if cw is None:
                ignored[f"degenerate_{ftype}"] += 1
                continue
            crosswalks.append(cw)
            used["crosswalk"] += 1
        elif ftype in OTHER_POLYLINE_TYPES | OTHER_POLYGON_TYPES | OTHER_POINT_TYPES:
            shape = _other_feature(feat, ftype, path, where)
            if shape is None:
                ignored[f"degenerate_{ftype}"] += 1
                continue
            others.append(shape)
            other_types.append(ftype)
            used[ftype.lower()] += 1
        else:
            ignored[ftype] += 1

    attrs: dict[str, Any] = {}
    if options.drivable_rings is None and not (use_rings and boundary) and edges:
        attrs["drivable_area_source"] = "road_edges"  # the road side of the edges
        if boundary:
            ignored["boundary_ring_unused"] += len(boundary)
        rings: tuple[FloatArray, ...] = ()
    elif options.drivable_rings is not None:
        rings = tuple(options.drivable_rings)
        attrs["drivable_area_source"] = "external"
        if boundary:
            ignored["boundary_ring_replaced"] += len(boundary)
    elif use_rings and boundary:
        rings = tuple(boundary)
        attrs["drivable_area_source"] = "boundary_rings"
        used["boundary_ring"] += len(boundary)
    else:
        rings = ()
        attrs["drivable_area_source"] = "none"
        if boundary:
            ignored["boundary_ring_unused"] += len(boundary)

    orientation: tuple[EdgeOrientation, ...] = ()
    rule = road_edge_orientation_rule(dataset, options.orient_road_edges)
    chains, attrs["road_edges_joined"] = join_polyline_chains(edges)
    if chains and rule == "nearest lane":
        edges_t, orientation = orient_road_edges(
            chains, centerlines, max_distance=options.road_edge_search_radius
        )
    else:
        edges_t = chains
    attrs["road_edge_orientation_rule"] = rule
    attrs["road_edge_orientation"] = orientation
    attrs["road_edges_undecided"] = sum(not o.decided for o in orientation)
    attrs["sidewalk_polygons"] = tuple(sidewalks)
    attrs["map_feature_counts"] = dict(used)
    attrs["ignored_map_features"] = dict(ignored)
    attrs["legacy_nuscenes_converter"] = legacy
    md = MapData(
        drivable_rings=rings,
        centerlines=tuple(centerlines),
        centerline_is_connector=np.asarray(connector, dtype=bool),
        road_edges=edges_t,
        road_lines=tuple(lines),
        road_line_types=tuple(line_types),
        crosswalks=tuple(crosswalks),
        other_polylines=tuple(others),
        other_polyline_types=tuple(other_types),
    )
    return md, attrs


def convert_scenarionet_scenario(
    raw: Mapping[str, Any],
    path: str | os.PathLike[str] = "<memory>",
    options: ScenarioNetOptions | None = None,
) -> Scene:
    """Convert an unpickled ScenarioNet scenario dict into a :class:`Scene`.

    Time grid: ``metadata.ts`` when present (must have ``length`` entries), else
    ``arange(length) * metadata.sample_rate``. Targets: ``metadata.tracks_to_predict``, by
    ``track_index`` when it points at the same id, else by id. ``sdc_index`` from
    ``metadata.sdc_id``. ``current_index``: ``metadata.current_time_index`` when present, else
    ``length - 1 - future_steps`` (see :class:`ScenarioNetOptions`).

    Args:
        raw: the scenario dict.
        path: file name used in error messages and kept in ``attributes["path"]``.
        options: conversion options; defaults to :class:`ScenarioNetOptions()`.

    Returns:
        The scene. ``attributes`` holds ``format``, ``path``, ``version``, ``raw_object_types``,
        ``repairs`` (counts, e.g. ``{"nan_position": 2}``), ``drivable_area_source``,
        ``map_feature_counts``, ``ignored_map_features``, ``road_edge_orientation_rule``,
        ``road_edge_orientation`` (one entry per joined road edge), ``road_edges_joined``,
        ``sidewalk_polygons``, ``current_index_rule`` and ``legacy_nuscenes_converter``.

    Raises:
        DataFormatError: naming the file and field on any structural problem (missing key,
            wrong shape, inconsistent length, unknown target/sdc id), or on a NaN at a valid step
            when ``options.nan_policy == "raise"``.
    """
    opts = options or ScenarioNetOptions()
    p = Path(path)
    meta = _get(raw, "metadata", p, "")
    length_raw = _get(raw, "length", p, "")
    try:
        length = int(length_raw)
    except (TypeError, ValueError) as exc:
        raise DataFormatError(p, "length", "an integer", repr(length_raw)) from exc
    if length < 1:
        raise DataFormatError(p, "length", "a positive integer", str(length))
    scenario_id = str(raw.get("id", meta.get("scenario_id", meta.get("id", p.stem))))

    if "ts" in meta:
        ts = _array(meta["ts"], p, "metadata.ts", [(length,)])
    elif "sample_rate" in meta:
        ts = np.arange(length, dtype=np.float64) * float(meta["sample_rate"])
    else:
        raise DataFormatError(p, "metadata.ts", "'ts' or 'sample_rate'", "neither")
    if length > 1 and not (np.diff(ts) > 0).all():
        raise DataFormatError(
            p, "metadata.ts", "strictly increasing times", "a non-increasing grid"
        )

    legacy = _legacy_nuscenes(raw)
    tracks, raw_types, repairs = _convert_tracks(raw, p, length, opts)
    index_of = {tid: i for i, tid in enumerate(tracks.ids)}

    targets: list[int] = []
    ttp = meta.get("tracks_to_predict") or {}
    if not isinstance(ttp, Mapping):
        raise DataFormatError(p, "metadata.tracks_to_predict", "a dict", type(ttp).__name__)
    for key, entry in ttp.items():
        tid = str(entry.get("track_id", key)) if isinstance(entry, Mapping) else str(key)
        idx = entry.get("track_index") if isinstance(entry, Mapping) else None
        if idx is not None and 0 <= int(idx) < tracks.num_agents and tracks.ids[int(idx)] == tid:
            targets.append(int(idx))
        elif tid in index_of:
            targets.append(index_of[tid])
        else:
            raise DataFormatError(
                p, f"metadata.tracks_to_predict['{key}']", "the id of a track", repr(tid)
            )

    sdc_index: int | None = None
    sdc_id = meta.get("sdc_id")
    if sdc_id is not None:
        if str(sdc_id) not in index_of:
            raise DataFormatError(p, "metadata.sdc_id", "the id of a track", repr(sdc_id))
        sdc_index = index_of[str(sdc_id)]

    dataset = str(meta.get("dataset", "unknown"))
    current: int | None
    if meta.get("current_time_index") is not None:
        current = int(meta["current_time_index"])
        rule = "metadata.current_time_index"
    elif opts.future_steps is not None:
        current = length - 1 - opts.future_steps
        rule = f"length - 1 - {opts.future_steps} (option)"
    elif dataset == "nuscenes" and targets:
        current = length - 61
        rule = "length - 61 (nuScenes prediction: 6 s future at 10 Hz)"
    else:
        current = None
        rule = "none"
    if current is not None and not 0 <= current < length:
        raise DataFormatError(p, "current_index", f"an index in [0, {length})", str(current))

    map_data, map_attrs = _convert_map(raw, p, opts, legacy, dataset)
    attributes: dict[str, Any] = {
        "format": SOURCE_NAME,
        "path": str(p),
        "version": raw.get("version"),
        "raw_object_types": raw_types,
        "repairs": dict(repairs),
        "current_index_rule": rule,
        **map_attrs,
    }
    return Scene(
        scenario_id=scenario_id,
        source=opts.source or dataset,
        map_name=str(meta.get("map", "")),
        timestamps=ts,
        tracks=tracks,
        map=map_data,
        target_indices=np.asarray(targets, dtype=np.int64),
        current_index=current,
        sdc_index=sdc_index,
        attributes=attributes,
    )


def read_scenarionet_pickle(
    path: str | os.PathLike[str], options: ScenarioNetOptions | None = None
) -> Scene:
    """Read one ScenarioNet scenario pickle.

    Args:
        path: the ``.pkl`` file.
        options: conversion options.

    Returns:
        The scene (see :func:`convert_scenarionet_scenario`).

    Raises:
        FileNotFoundError: if the file does not exist.
        DataFormatError: truncated/corrupt pickle (field ``'<file>'``) or bad structure.
    """
    opts = options or ScenarioNetOptions()
    raw = load_scenarionet_pickle(path, trusted=opts.trusted)
    return convert_scenarionet_scenario(raw, path, opts)


@dataclass(frozen=True)
class ScenarioNetIndex:
    """Files of a ScenarioNet dataset directory, as its index files list them.

    Attributes:
        root: the dataset directory.
        files: scenario files listed by the index, in index order (may not exist: see
            ``missing``).
        missing: listed files that do not exist.
        unindexed: ``.pkl`` files found in the directory tree that no index lists.
        index_files: the index files used (empty for a directory of loose pickles).
    """

    root: Path
    files: tuple[Path, ...]
    missing: tuple[Path, ...] = ()
    unindexed: tuple[Path, ...] = ()
    index_files: tuple[Path, ...] = field(default_factory=tuple)


def is_scenarionet_dir(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a directory with a ScenarioNet index file at its top level."""
    p = Path(path)
    return p.is_dir() and any((p / f).is_file() for f in INDEX_FILES)


def index_scenarionet_dir(
    root: str | os.PathLike[str], trusted: bool = False, recurse_unindexed: bool = True
) -> ScenarioNetIndex:
    """List the scenario files of a ScenarioNet dataset directory.

    ``dataset_mapping.pkl`` (file -> sub-folder, ``""`` = the directory itself) gives the
    locations; ``dataset_summary.pkl`` (file -> metadata) lists files in the directory itself when
    there is no mapping. With both, the mapping's order is used and files only in the summary are
    looked up in the directory itself. With neither, every ``*.pkl`` in the directory (not
    recursively) is a scenario.

    Args:
        root: dataset directory.
        trusted: unpickle the index files without the allow-list.
        recurse_unindexed: also search sub-folders for ``.pkl`` files no index lists.

    Returns:
        The index.

    Raises:
        NotADirectoryError: if ``root`` is not a directory.
        DataFormatError: if an index file is corrupt or not a dict.
    """
    r = Path(root)
    if not r.is_dir():
        raise NotADirectoryError(str(r))
    used: list[Path] = []
    mapping: dict[str, str] = {}
    summary_names: list[str] = []
    if (r / MAPPING_FILE).is_file():
        m = _load_pickle(r / MAPPING_FILE, trusted)
        if not isinstance(m, Mapping):
            raise DataFormatError(r / MAPPING_FILE, "<root>", "a dict", type(m).__name__)
        mapping = {str(k): str(v) for k, v in m.items()}
        used.append(r / MAPPING_FILE)
    if (r / SUMMARY_FILE).is_file():
        s = _load_pickle(r / SUMMARY_FILE, trusted)
        if not isinstance(s, Mapping):
            raise DataFormatError(r / SUMMARY_FILE, "<root>", "a dict", type(s).__name__)
        summary_names = [str(k) for k in s]
        used.append(r / SUMMARY_FILE)

    files: list[Path] = []
    if used:
        names = list(mapping) + [n for n in summary_names if n not in mapping]
        for name in names:
            files.append(r / mapping.get(name, "") / name)
    else:
        files = sorted(f for f in r.glob("*.pkl") if f.name not in INDEX_FILES)

    listed = {f.resolve() for f in files}
    missing = tuple(f for f in files if not f.is_file())
    pattern = "**/*.pkl" if recurse_unindexed else "*.pkl"
    unindexed = tuple(
        sorted(
            f
            for f in r.glob(pattern)
            if f.name not in INDEX_FILES and f.resolve() not in listed and f.is_file()
        )
    )
    return ScenarioNetIndex(r, tuple(files), missing, unindexed, tuple(used))


def discover_scenarionet_dirs(root: str | os.PathLike[str]) -> list[Path]:
    """Find the ScenarioNet dataset directories in a directory tree.

    A directory with an index file (:data:`INDEX_FILES`) is one dataset; its sub-folders are not
    searched further (the index covers them, and files it does not list are reported by
    :func:`iter_scenarionet_dir`). A directory without index files but with ``*.pkl`` files is a
    dataset of loose pickles, and its sub-folders are searched too. Other directories are
    searched recursively, in sorted order.

    Args:
        root: a directory.

    Returns:
        Dataset directories, in sorted depth-first order.
    """
    r = Path(root)
    if is_scenarionet_dir(r):
        return [r]
    out: list[Path] = []
    if any(f.is_file() for f in r.glob("*.pkl")):
        out.append(r)
    for sub in sorted(p for p in r.iterdir() if p.is_dir()):
        out.extend(discover_scenarionet_dirs(sub))
    return out


def iter_scenarionet_dir(
    root: str | os.PathLike[str],
    options: ScenarioNetOptions | None = None,
    report: ReadReport | None = None,
    on_error: Literal["skip", "raise"] = "skip",
    source_name: str = SOURCE_NAME,
) -> Iterator[Scene]:
    """Read every scenario of a ScenarioNet dataset directory.

    Files come from :func:`index_scenarionet_dir`. Each problem is counted in ``report`` under
    ``source_name``: listed files that do not exist (``"missing file"``), ``.pkl`` files no index
    lists (``"not in dataset index"``: they are not read, since a partial index usually means
    they belong to another split), and files that fail to convert (``"DataFormatError"``), the
    latter only when ``on_error == "skip"``. Repairs inside read scenes are added too.

    Args:
        root: dataset directory (with or without index files).
        options: conversion options.
        report: where to count; a fresh one is used (and discarded) if None.
        on_error: ``"skip"`` counts and continues on a bad file; ``"raise"`` re-raises.
        source_name: key in the report.

    Yields:
        Scenes in index order.

    Raises:
        DataFormatError: on a bad file when ``on_error == "raise"``, or a corrupt index file.
    """
    rep = report if report is not None else ReadReport()
    idx = index_scenarionet_dir(root, trusted=(options or ScenarioNetOptions()).trusted)
    rep.counts(source_name)
    for f in idx.unindexed:
        rep.add_skip(source_name, "not in dataset index", f)
    missing = set(idx.missing)
    for f in idx.files:
        if f in missing:
            if on_error == "raise":
                raise FileNotFoundError(str(f))
            rep.add_skip(source_name, "missing file", f)
            continue
        try:
            scene = read_scenarionet_pickle(f, options)
        except DataFormatError as exc:
            if on_error == "raise":
                raise
            rep.add_skip(source_name, "DataFormatError", f, str(exc))
            continue
        rep.add_read(source_name, scene.attributes.get("repairs"))
        yield scene


def with_drivable_rings(
    scene: Scene, rings: Sequence[FloatArray], source: str = "external"
) -> Scene:
    """Return ``scene`` with its drivable rings replaced.

    Args:
        scene: any scene.
        rings: new rings (same frame).
        source: recorded in ``attributes["drivable_area_source"]``.

    Returns:
        A new scene (the input is frozen and left unchanged).
    """
    attrs = dict(scene.attributes)
    attrs["drivable_area_source"] = source
    return replace(scene, map=replace(scene.map, drivable_rings=tuple(rings)), attributes=attrs)
