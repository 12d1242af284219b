"""Argoverse 2 motion-forecasting scenarios (one directory per scenario).

Files::

    scenario_<id>.parquet          one row per (track, timestep): observed, track_id, object_type,
                                   object_category, timestep, position_x/y, heading, velocity_x/y,
                                   scenario_id, start/end_timestamp, num_timestamps,
                                   focal_track_id, city
    log_map_archive_<id>.json      drivable_areas, lane_segments (with centerline), pedestrian
                                   crossings, all in city coordinates

110 steps at 10 Hz: 50 observed (``current_index = 49``) and 60 future. Targets are the focal
track and the scored tracks (``object_category`` 3 and 2); the recording vehicle is the track
``"AV"``. AV2 scenarios carry no box sizes: sizes are nominal per object type
(:data:`NOMINAL_SIZE`, flagged by ``attributes["size_is_nominal"]``). The map is read by
:func:`~ontrack.data.readers.argoverse2.maps.read_av2_map`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from ontrack._arrow import read_parquet
from ontrack.data.errors import DataFormatError
from ontrack.data.readers._files import check_columns, decoding
from ontrack.data.readers._tracks import TrackArrays
from ontrack.data.readers.argoverse2.maps import (
    Av2Backend,
    Av2MapOptions,
    read_av2_map,
    uses_av2,
)
from ontrack.data.scene import SAMPLE_IDS_ATTRIBUTE, ObjectType, Scene

__all__ = [
    "AV2_SCENARIO_SOURCE",
    "NOMINAL_SIZE",
    "find_scenario_files",
    "is_av2_scenario_dir",
    "read_av2_scenario",
]

#: Report key.
AV2_SCENARIO_SOURCE = "av2"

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

#: Forecasting object types -> common types.
SCENARIO_TYPE_MAP: dict[str, ObjectType] = {
    "vehicle": ObjectType.VEHICLE,
    "bus": ObjectType.VEHICLE,
    "pedestrian": ObjectType.PEDESTRIAN,
    "cyclist": ObjectType.CYCLIST,
    "motorcyclist": ObjectType.CYCLIST,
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


def _read_parquet(path: Path) -> pa.Table:
    with decoding(path, "a parquet file", (pa.ArrowInvalid, OSError)):
        schema = pq.read_schema(path)
    check_columns(path, schema.names, SCENARIO_COLUMNS)
    with decoding(path, "a parquet file", (pa.ArrowInvalid, OSError)):
        return read_parquet(path)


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
    backend: Av2Backend = "auto",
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
    use_av2 = uses_av2(backend)
    rows, timestamps, num_t = _scenario_rows(parquet, table, use_av2)
    track_ids = rows["track_id"].astype(str)
    steps = rows["timestep"].astype(np.int64)
    if steps.min() < 0 or steps.max() >= num_t:
        raise DataFormatError(
            parquet, "timestep", f"values in [0, {num_t})", f"[{steps.min()}, {steps.max()}]"
        )
    ids = sorted(set(track_ids.tolist()))
    index_of = {t: i for i, t in enumerate(ids)}
    row_track = np.asarray([index_of[t] for t in track_ids], dtype=np.int64)
    if len(np.unique(row_track * num_t + steps)) != len(row_track):
        raise DataFormatError(parquet, "timestep", "one row per track and step", "duplicates")
    arr = _track_states(rows, row_track, steps, len(ids), num_t)
    nan_steps = arr.invalidate_non_finite()
    raw_type, category = _types_and_categories(rows, row_track, len(ids))
    for i, ty in enumerate(raw_type):
        arr.size[i, arr.valid[i]] = NOMINAL_SIZE.get(ty, _NOMINAL_OTHER)
    targets = _targets(parquet, str(rows["focal_track_id"][0]), index_of, category)
    observed = rows["observed"].astype(bool)
    current = int(steps[observed].max()) if observed.any() else None

    given_ids = _given_sample_ids(table, index_of)
    map_data, map_info = read_av2_map(map_path, map_options, backend=backend)
    repairs: dict[str, int] = {"nan_state": nan_steps} if nan_steps else {}
    repairs.update(map_info.pop("repairs"))
    tracks = arr.to_tracks(ids, (SCENARIO_TYPE_MAP.get(t, ObjectType.OTHER) for t in raw_type))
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
            "repairs": repairs,
            **map_info,
            **({SAMPLE_IDS_ATTRIBUTE: given_ids} if given_ids else {}),
        },
    )


def _given_sample_ids(table: pa.Table, index_of: dict[str, int]) -> dict[int, str]:
    """Track index -> sample id named in the schema metadata (``ontrack attack export``)."""
    raw = (table.schema.metadata or {}).get(b"ontrack")
    if raw is None:
        return {}
    try:
        ids = json.loads(raw).get("sample_ids", {})
    except (ValueError, AttributeError):
        return {}
    return {index_of[t]: str(v) for t, v in ids.items() if t in index_of}


def _scenario_rows(
    parquet: Path, table: pa.Table, use_av2: bool
) -> tuple[dict[str, Any], Any, int]:
    """The scenario's rows (one per track and step), its time grid and its number of steps.

    Args:
        parquet: the scenario file.
        table: its table (columns checked, at least one row).
        use_av2: read the rows through the ``av2`` package (its timestamps) instead of pyarrow
            (``num_timestamps`` times evenly from ``start_timestamp`` to ``end_timestamp``).

    Returns:
        ``(rows, timestamps, num_t)``: column name -> ``(R,)`` values (see
        :data:`SCENARIO_COLUMNS`; per-scenario columns may hold one value), the step times in
        seconds from the first step, and ``num_timestamps``.
    """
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
    return rows, (ts_ns - ts_ns[0]) / 1e9, num_t


def _track_states(
    rows: dict[str, Any], row_track: NDArray[np.int64], steps: NDArray[np.int64], a: int, t: int
) -> TrackArrays:
    """``(a, t)`` track arrays holding every row's position, heading and velocity (valid there)."""
    arr = TrackArrays.zeros(a, t)
    arr.position[row_track, steps, 0] = rows["position_x"].astype(np.float64)
    arr.position[row_track, steps, 1] = rows["position_y"].astype(np.float64)
    arr.heading[row_track, steps] = rows["heading"].astype(np.float64)
    arr.velocity[row_track, steps, 0] = rows["velocity_x"].astype(np.float64)
    arr.velocity[row_track, steps, 1] = rows["velocity_y"].astype(np.float64)
    arr.valid[row_track, steps] = True
    return arr


def _types_and_categories(
    rows: dict[str, Any], row_track: NDArray[np.int64], a: int
) -> tuple[list[str], NDArray[np.int64]]:
    """Per track, its source ``object_type`` (of its last row) and highest ``object_category``.

    Returns:
        ``(types, category (a,))``: category 3 is the focal track, 2 a scored one.
    """
    raw_type = [""] * a
    category = np.zeros(a, dtype=np.int64)
    for i, ty, cat in zip(
        row_track.tolist(), rows["object_type"].astype(str), rows["object_category"], strict=True
    ):
        raw_type[i] = str(ty)
        category[i] = max(category[i], int(cat))
    return raw_type, category


def _targets(
    parquet: Path, focal: str, index_of: dict[str, int], category: NDArray[np.int64]
) -> list[int]:
    """The focal track, then the scored tracks (category 2) in track order.

    Raises:
        DataFormatError: ``focal`` names no track.
    """
    if focal not in index_of:
        raise DataFormatError(parquet, "focal_track_id", "the id of a track", repr(focal))
    return [index_of[focal]] + [
        i for i in np.flatnonzero(category == 2).tolist() if i != index_of[focal]
    ]
