"""A :class:`~ontrack.data.scene.Scene` as a ScenarioNet scenario pickle (the mirror of the reader).

The dict written is what :mod:`ontrack.data.readers.scenarionet` reads back into the same scene
(and what UniTraj, MetaDrive and the ScenarioNet tools read; it passes MetaDrive's
``ScenarioDescription.sanity_check``): only plain Python containers, strings, numbers and numpy
arrays, so the reader's pickle allow-list accepts it.

Layout::

    id, version, length
    metadata: id, scenario_id, dataset (the scene's source), map, ts, sample_rate,
              metadrive_processed (False), coordinate ("right-handed"), sdc_id (when known),
              current_time_index, tracks_to_predict {track id: {track_index, track_id,
              object_type, difficulty, sample_id (when given)}}, ontrack (export details)
    tracks[id]: type (an ObjectType value), state {position (T, 3), heading (T,),
              velocity (T, 2), valid (T,) float, length, width, height (T,)},
              metadata {type, object_id, track_length, original_type}
    dynamic_map_states: {}
    map_features:
        boundary_<k>       ROAD_LINE_SOLID_SINGLE_WHITE polyline, one drivable ring each (closed)
        lane_<k>           LANE_SURFACE_STREET, or LANE_SURFACE_UNSTRUCTURE for connectors
        road_edge_<k>      ROAD_EDGE_BOUNDARY polyline (road on the left, as stored)
        road_line_<k>      the line's own type (ROAD_LINE_* for readers that read it back)
        crosswalk_<k>      CROSSWALK polygon
        other_<k>          LANE_BIKE_LANE polyline, DRIVEWAY polygon, STOP_SIGN position

Invalid steps hold zeros (MetaDrive's valid check). Elevation is not kept by the scene type:
z is written as 0. The reader recomputes centreline yaws from the geometry, as it does for every
ScenarioNet file.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.scene import FloatArray, ObjectType, Scene

__all__ = ["scenario_dict", "write_scenarionet_index", "write_scenarionet_pickle"]

#: ``version`` of the written files.
VERSION = "ontrack-1"

_OBJECT_TYPES = {t.value for t in ObjectType}


def _xyz(points: FloatArray) -> FloatArray:
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    return np.column_stack([xy, np.zeros(len(xy))])


def _closed(ring: FloatArray) -> FloatArray:
    xy = np.asarray(ring, dtype=np.float64)[:, :2]
    if len(xy) and not np.array_equal(xy[0], xy[-1]):
        xy = np.concatenate([xy, xy[:1]])
    return xy


def _tracks(scene: Scene) -> dict[str, Any]:
    tr = scene.tracks
    raw_types = scene.attributes.get("raw_object_types")
    out: dict[str, Any] = {}
    for i, tid in enumerate(tr.ids):
        ok = np.asarray(tr.valid[i], dtype=bool)
        kind = str(tr.object_type[i])
        kind = kind if kind in _OBJECT_TYPES else ObjectType.OTHER.value
        size = np.where(ok[:, None], np.nan_to_num(tr.size[i]), 0.0)
        original = str(raw_types[i]) if raw_types is not None and i < len(raw_types) else kind
        out[str(tid)] = {
            "type": kind,
            "state": {
                "position": np.where(ok[:, None], _xyz(tr.position[i]), 0.0),
                "heading": np.where(ok, tr.heading[i], 0.0).astype(np.float64),
                "velocity": np.where(ok[:, None], tr.velocity[i], 0.0).astype(np.float64),
                "valid": ok.astype(np.float64),
                "length": size[:, 0].copy(),
                "width": size[:, 1].copy(),
                "height": np.zeros(len(ok)),
            },
            "metadata": {
                "type": kind,
                "object_id": str(tid),
                "track_length": len(ok),
                "original_type": original,
            },
        }
    return out


def _map_features(scene: Scene) -> dict[str, Any]:
    m = scene.map
    feats: dict[str, Any] = {}
    for k, ring in enumerate(m.drivable_rings):
        feats[f"boundary_{k}"] = {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": _closed(ring)}
    connector = np.asarray(m.centerline_is_connector, dtype=bool)
    for k, line in enumerate(m.centerlines):
        is_conn = bool(connector[k]) if k < len(connector) else False
        kind = "LANE_SURFACE_UNSTRUCTURE" if is_conn else "LANE_SURFACE_STREET"
        feats[f"lane_{k}"] = {"type": kind, "polyline": _xyz(line)}
    for k, edge in enumerate(m.road_edges):
        feats[f"road_edge_{k}"] = {"type": "ROAD_EDGE_BOUNDARY", "polyline": _xyz(edge)}
    for k, (line, kind) in enumerate(zip(m.road_lines, m.road_line_types, strict=False)):
        name = kind if kind.startswith("ROAD_LINE") else f"ROAD_LINE_{kind}"
        feats[f"road_line_{k}"] = {"type": name, "polyline": _xyz(line)}
    for k, ring in enumerate(m.crosswalks):
        feats[f"crosswalk_{k}"] = {"type": "CROSSWALK", "polygon": _xyz(_closed(ring))}
    for k, (shape, kind) in enumerate(zip(m.other_polylines, m.other_polyline_types, strict=False)):
        pts = np.asarray(shape, dtype=np.float64)
        if kind == "STOP_SIGN" or len(pts) == 1:
            feats[f"other_{k}"] = {"type": "STOP_SIGN", "position": _xyz(pts[:1])[0]}
        elif kind == "DRIVEWAY":
            feats[f"other_{k}"] = {"type": "DRIVEWAY", "polygon": _xyz(pts)}
        else:
            feats[f"other_{k}"] = {"type": "LANE_BIKE_LANE", "polyline": _xyz(pts)}
    return feats


def _plain(value: Any) -> Any:
    """JSON-like metadata with numpy scalars as Python numbers (MetaDrive's type check)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def scenario_dict(
    scene: Scene,
    *,
    sample_ids: Mapping[int, str] | None = None,
    extra_metadata: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ScenarioNet scenario dict of a scene (see the module docs).

    Args:
        scene: the scene (world frame).
        sample_ids: target track index -> the sample id its sample should have when read back
            (``tracks_to_predict[id]["sample_id"]``).
        extra_metadata: JSON-able details stored under ``metadata["ontrack"]``.

    Returns:
        The dict.
    """
    tr = scene.tracks
    ttp: dict[str, Any] = {}
    for i in np.asarray(scene.target_indices, dtype=np.int64).tolist():
        tid = str(tr.ids[i])
        entry: dict[str, Any] = {
            "track_index": int(i),
            "track_id": tid,
            "object_type": str(tr.object_type[i]),
            "difficulty": 0,
        }
        if sample_ids is not None and i in sample_ids:
            entry["sample_id"] = str(sample_ids[i])
        ttp[tid] = entry
    ts = np.asarray(scene.timestamps, dtype=np.float64)
    meta: dict[str, Any] = {
        "id": scene.scenario_id,
        "scenario_id": scene.scenario_id,
        "dataset": scene.source,
        "map": scene.map_name,
        "ts": ts,
        "sample_rate": float(np.median(np.diff(ts))) if len(ts) > 1 else 0.1,
        "metadrive_processed": False,
        "coordinate": "right-handed",
        "tracks_to_predict": ttp,
        "ontrack": _plain(dict(extra_metadata or {})),
    }
    if scene.current_index is not None:
        meta["current_time_index"] = int(scene.current_index)
    if scene.sdc_index is not None:
        meta["sdc_id"] = str(tr.ids[scene.sdc_index])
    return {
        "id": scene.scenario_id,
        "version": VERSION,
        "length": int(tr.num_steps),
        "metadata": meta,
        "tracks": _tracks(scene),
        "dynamic_map_states": {},
        "map_features": _map_features(scene),
    }


def write_scenarionet_pickle(
    scene: Scene,
    path: str | os.PathLike[str],
    *,
    sample_ids: Mapping[int, str] | None = None,
    extra_metadata: Mapping[str, Any] | None = None,
) -> None:
    """Write :func:`scenario_dict` of ``scene`` to ``path`` (a new file; never overwritten).

    Raises:
        FileExistsError: if ``path`` exists.
    """
    raw = scenario_dict(scene, sample_ids=sample_ids, extra_metadata=extra_metadata)
    with Path(path).open("xb") as f:
        pickle.dump(raw, f, protocol=4)


def write_scenarionet_index(
    directory: str | os.PathLike[str], summaries: Mapping[str, Any]
) -> None:
    """Write ``dataset_summary.pkl`` (file name -> metadata) and ``dataset_mapping.pkl``.

    Args:
        directory: the dataset directory; the scenario files lie in it (mapping ``""``).
        summaries: file name -> its scenario's ``metadata``.
    """
    root = Path(directory)
    with (root / "dataset_summary.pkl").open("xb") as f:
        pickle.dump({str(k): v for k, v in summaries.items()}, f, protocol=4)
    with (root / "dataset_mapping.pkl").open("xb") as f:
        pickle.dump({str(k): "" for k in summaries}, f, protocol=4)
