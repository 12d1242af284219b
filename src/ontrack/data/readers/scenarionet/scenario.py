"""One ScenarioNet scenario -> :class:`~ontrack.data.scene.Scene`.

What is read (``scenario`` is the unpickled dict)::

    scenario["id"], ["length"], ["version"]
    scenario["metadata"]: "dataset", "map", "sdc_id", "ts" (or "sample_rate"),
                          "tracks_to_predict" {id: {"track_index", "track_id", ...}},
                          "current_time_index" (optional)
    scenario["tracks"][id]: see :mod:`~ontrack.data.readers.scenarionet.tracks`
    scenario["map_features"][id]: see :mod:`~ontrack.data.readers.scenarionet.map_features`
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.readers.scenarionet.loading import (
    field_of,
    float_array,
    load_scenarionet_pickle,
)
from ontrack.data.readers.scenarionet.map_features import convert_map
from ontrack.data.readers.scenarionet.options import (
    ScenarioNetOptions,
    current_index_rule,
    is_legacy_nuscenes,
)
from ontrack.data.readers.scenarionet.tracks import convert_tracks
from ontrack.data.scene import SAMPLE_IDS_ATTRIBUTE, FloatArray, Scene, Tracks

__all__ = [
    "SOURCE_NAME",
    "convert_scenarionet_scenario",
    "read_scenarionet_pickle",
    "with_drivable_rings",
]

#: Key of this format in a :class:`~ontrack.data.readers.report.ReadReport`.
SOURCE_NAME = "scenarionet"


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
        ``repairs`` (counts, e.g. ``{"nan_position": 2}``, and the map's dropped rings),
        ``drivable_area_source``,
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
    meta = field_of(raw, "metadata", p, "")
    length = _scenario_length(raw, p)
    scenario_id = str(raw.get("id", meta.get("scenario_id", meta.get("id", p.stem))))
    ts = _time_grid(meta, length, p)
    legacy = is_legacy_nuscenes(raw)
    tracks, raw_types, repairs = convert_tracks(raw, p, length, opts)
    index_of = {tid: i for i, tid in enumerate(tracks.ids)}
    targets = _target_indices(meta, tracks, index_of, p)
    sample_ids = _given_sample_ids(meta, targets)
    sdc_index = _sdc_index(meta, index_of, p)
    dataset = str(meta.get("dataset", "unknown"))
    current, rule = current_index_rule(meta, length, opts.future_steps, dataset, bool(targets))
    if current is not None and not 0 <= current < length:
        raise DataFormatError(p, "current_index", f"an index in [0, {length})", str(current))

    map_data, map_attrs = convert_map(raw, p, opts, legacy, dataset)
    repairs.update(map_attrs.pop("repairs"))
    attributes: dict[str, Any] = {
        "format": SOURCE_NAME,
        "path": str(p),
        "version": raw.get("version"),
        "raw_object_types": raw_types,
        "repairs": dict(repairs),
        "current_index_rule": rule,
        **map_attrs,
    }
    if sample_ids:
        attributes[SAMPLE_IDS_ATTRIBUTE] = sample_ids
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


def _scenario_length(raw: Mapping[str, Any], p: Path) -> int:
    """``raw["length"]``, the number of time steps, as a positive integer.

    Raises:
        DataFormatError: missing, not an integer, or below 1.
    """
    length_raw = field_of(raw, "length", p, "")
    try:
        length = int(length_raw)
    except (TypeError, ValueError) as exc:
        raise DataFormatError(p, "length", "an integer", repr(length_raw)) from exc
    if length < 1:
        raise DataFormatError(p, "length", "a positive integer", str(length))
    return length


def _time_grid(meta: Mapping[str, Any], length: int, p: Path) -> FloatArray:
    """The ``(length,)`` step times, seconds: ``metadata.ts``, else ``sample_rate`` steps.

    Raises:
        DataFormatError: neither given, ``ts`` of another length, or times not increasing.
    """
    if "ts" in meta:
        ts = float_array(meta["ts"], p, "metadata.ts", [(length,)])
    elif "sample_rate" in meta:
        ts = np.arange(length, dtype=np.float64) * float(meta["sample_rate"])
    else:
        raise DataFormatError(p, "metadata.ts", "'ts' or 'sample_rate'", "neither")
    if length > 1 and not (np.diff(ts) > 0).all():
        raise DataFormatError(
            p, "metadata.ts", "strictly increasing times", "a non-increasing grid"
        )
    return ts


def _target_indices(
    meta: Mapping[str, Any], tracks: Tracks, index_of: Mapping[str, int], p: Path
) -> list[int]:
    """Track indices of ``metadata.tracks_to_predict``, in its order.

    An entry's ``track_index`` is used when it points at a track of the entry's id
    (``track_id``, else its key); otherwise the id is looked up.

    Raises:
        DataFormatError: ``tracks_to_predict`` not a dict, or an entry naming no track.
    """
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
    return targets


def _given_sample_ids(meta: Mapping[str, Any], targets: list[int]) -> dict[int, str]:
    """Target index -> the ``sample_id`` its ``tracks_to_predict`` entry names (exports do)."""
    entries = list((meta.get("tracks_to_predict") or {}).values())
    return {
        t: str(e["sample_id"])
        for t, e in zip(targets, entries, strict=True)
        if isinstance(e, Mapping) and e.get("sample_id") is not None
    }


def _sdc_index(meta: Mapping[str, Any], index_of: Mapping[str, int], p: Path) -> int | None:
    """Track index of ``metadata.sdc_id`` (the recording vehicle), or None when not given.

    Raises:
        DataFormatError: the id names no track.
    """
    sdc_id = meta.get("sdc_id")
    if sdc_id is None:
        return None
    if str(sdc_id) not in index_of:
        raise DataFormatError(p, "metadata.sdc_id", "the id of a track", repr(sdc_id))
    return index_of[str(sdc_id)]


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
