"""Argoverse 2 annotated sensor logs (one directory per log).

Files::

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

The map is read by :func:`~ontrack.data.readers.argoverse2.maps.read_av2_map`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
from numpy.typing import NDArray

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._files import check_columns, decoding
from ontrack.data.readers._tracks import TrackArrays
from ontrack.data.readers.argoverse2.maps import Av2Backend, Av2MapOptions, read_av2_map
from ontrack.data.scene import BoolArray, FloatArray, ObjectType, Scene

__all__ = [
    "AV2_LOG_SOURCE",
    "EGO_SIZE",
    "find_log_files",
    "is_av2_log_dir",
    "quat_to_rotation",
    "read_av2_log",
]

#: Report key.
AV2_LOG_SOURCE = "av2-log"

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

#: Sensor-dataset cuboid categories -> common types (anything else: OTHER).
LOG_CATEGORY_MAP: dict[str, ObjectType] = {
    **{
        c: ObjectType.VEHICLE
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
    "PEDESTRIAN": ObjectType.PEDESTRIAN,
    **{c: ObjectType.CYCLIST for c in ("BICYCLIST", "MOTORCYCLIST", "WHEELED_RIDER", "BICYCLE")},
}

#: (length, width) of the AV2 ego vehicle, as given by the logs that annotate it.
EGO_SIZE = (4.877, 2.0)

_SWEEP_PERIOD_NS = 100_000_000
_POSE_TOLERANCE_NS = 10_000_000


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
    with decoding(path, "a feather file", (pa.ArrowInvalid, OSError)):
        table = feather.read_table(path)
    check_columns(path, table.schema.names, required)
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


def _sweep_grid(
    ann_path: Path, timestamps_ns: Any
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The 10 Hz time grid of a log's annotated sweeps.

    Args:
        ann_path: the annotation file (named in errors).
        timestamps_ns: ``(N,)`` sweep time of every annotation row.

    Returns:
        ``(sweep_ns, grid, step_ns)``: the distinct sweep times ``(S,)`` sorted, the grid step of
        each ``(S,)``, and the sweep time per grid step ``(T,)`` (-1 where there is no sweep).

    Raises:
        DataFormatError: no sweep, or two sweeps in one 0.1 s period.
    """
    sweep_ns = np.unique(timestamps_ns.astype(np.int64))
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
    return sweep_ns, grid, step_ns


def _ego_poses(
    pose_path: Path, poses: dict[str, Any], sweep_ns: NDArray[np.int64]
) -> tuple[FloatArray, FloatArray, int]:
    """The ego pose (city <- ego) of every sweep.

    Args:
        pose_path: the pose file (named in errors).
        poses: its columns.
        sweep_ns: ``(S,)`` sweep times.

    Returns:
        ``(rotation (S, 3, 3), translation (S, 3), inexact)``, ``inexact`` the number of sweeps
        that took the nearest pose instead of one with their exact timestamp.

    Raises:
        DataFormatError: a sweep with no pose within 10 ms.
    """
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
    return r_pose, t_pose, inexact


def read_av2_log(
    path: str | os.PathLike[str],
    map_options: Av2MapOptions | None = None,
    backend: Av2Backend = "auto",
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
    sweep_ns, grid, step_ns = _sweep_grid(ann_path, ann["timestamp_ns"])
    num_t = len(step_ns)
    r_pose, t_pose, inexact = _ego_poses(pose_path, poses, sweep_ns)
    row_sweep, row_step = _annotation_steps(ann["timestamp_ns"], sweep_ns, grid)
    uuids = ann["track_uuid"].astype(str)
    cats = ann["category"].astype(str)
    ids, ego_id = _track_ids(ann_path, uuids, cats, row_step)
    add_ego = ego_id is None
    if add_ego:
        ids = ["ego", *ids]
    index_of = {u: i for i, u in enumerate(ids)}
    arr = TrackArrays.zeros(len(ids), num_t)
    row_track = np.asarray([index_of[u] for u in uuids], dtype=np.int64)
    _place_boxes(arr, ann_path, ann, row_track, row_step, r_pose[row_sweep], t_pose[row_sweep])
    if add_ego:
        _place_ego_from_poses(arr, grid, r_pose, t_pose)
    nan_steps = arr.invalidate_non_finite(check_velocity=False)
    t_sec = np.where(step_ns >= 0, (step_ns - sweep_ns[0]) / 1e9, np.arange(num_t) * 0.1)
    arr.velocity = _finite_difference_velocity(arr.position, arr.valid, t_sec)

    raw_type = _raw_types(len(ids), row_track, cats)
    map_data, map_info = read_av2_map(map_path, map_options, backend=backend)
    repairs: dict[str, int] = {}
    if nan_steps:
        repairs["nan_state"] = nan_steps
    if inexact:
        repairs["pose_nearest_timestamp"] = inexact
    repairs.update(map_info.pop("repairs"))
    return Scene(
        scenario_id=Path(path).name,
        source="av2",
        map_name=_city_of(map_path),
        timestamps=np.arange(num_t, dtype=np.float64) * 0.1,
        tracks=arr.to_tracks(ids, (LOG_CATEGORY_MAP.get(c, ObjectType.OTHER) for c in raw_type)),
        map=map_data,
        target_indices=np.zeros(0, dtype=np.int64),
        current_index=None,
        sdc_index=0 if ego_id is None else index_of[ego_id],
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


def _annotation_steps(
    timestamps_ns: Any, sweep_ns: NDArray[np.int64], grid: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(sweep (N,), step (N,))``: the sweep index and grid step of every annotation row."""
    sweep_of = {int(s): k for k, s in enumerate(sweep_ns)}
    row_sweep = np.asarray([sweep_of[int(s)] for s in timestamps_ns], dtype=np.int64)
    return row_sweep, grid[row_sweep]


def _track_ids(
    ann_path: Path, uuids: NDArray[np.str_], cats: NDArray[np.str_], row_step: NDArray[np.int64]
) -> tuple[list[str], str | None]:
    """The log's annotated track ids in order, and the id of its ``EGO_VEHICLE`` track.

    Tracks are ordered by the step they first appear at, then by id.

    Returns:
        ``(ids, ego)``: ``ego`` is None when no track is of category ``EGO_VEHICLE``.

    Raises:
        DataFormatError: more than one ``EGO_VEHICLE`` track.
    """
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
    return ids, (str(ego_ids[0]) if ego_ids else None)


def _raw_types(num_tracks: int, row_track: NDArray[np.int64], cats: NDArray[np.str_]) -> list[str]:
    """Each track's annotation category (of its last row).

    A track without rows (the ego track built from the poses) is ``EGO_VEHICLE``.
    """
    raw_type = ["EGO_VEHICLE"] * num_tracks
    for i, c in zip(row_track.tolist(), cats.tolist(), strict=True):
        raw_type[i] = c
    return raw_type


def _place_boxes(
    arr: TrackArrays,
    ann_path: Path,
    ann: dict[str, Any],
    row_track: NDArray[np.int64],
    row_step: NDArray[np.int64],
    r_pose: FloatArray,
    t_pose: FloatArray,
) -> None:
    """Write every annotation row's cuboid, moved to the city frame, into ``arr``.

    Args:
        arr: the track arrays (position, heading, size, valid are written).
        ann_path: the annotation file (named in errors).
        ann: its columns.
        row_track: ``(N,)`` track index of each row.
        row_step: ``(N,)`` grid step of each row.
        r_pose: ``(N, 3, 3)`` ego rotation (city <- ego) at each row's sweep.
        t_pose: ``(N, 3)`` ego translation at each row's sweep.

    Raises:
        DataFormatError: two rows of one track in one sweep.
    """
    num_t = arr.valid.shape[1]
    if len(np.unique(row_track * num_t + row_step)) != len(row_track):
        raise DataFormatError(
            ann_path, "track_uuid", "one cuboid per track and sweep", "duplicates"
        )
    r_box = quat_to_rotation(ann["qw"], ann["qx"], ann["qy"], ann["qz"])
    t_box = np.stack([ann["tx_m"], ann["ty_m"], ann["tz_m"]], axis=-1).astype(np.float64)
    city_t = np.einsum("nij,nj->ni", r_pose, t_box) + t_pose
    city_r = np.einsum("nij,njk->nik", r_pose, r_box)
    arr.position[row_track, row_step] = city_t[:, :2]
    arr.heading[row_track, row_step] = np.arctan2(city_r[:, 1, 0], city_r[:, 0, 0])
    arr.size[row_track, row_step, 0] = ann["length_m"].astype(np.float64)
    arr.size[row_track, row_step, 1] = ann["width_m"].astype(np.float64)
    arr.valid[row_track, row_step] = True


def _place_ego_from_poses(
    arr: TrackArrays, grid: NDArray[np.int64], r_pose: FloatArray, t_pose: FloatArray
) -> None:
    """Write the ego track (index 0) from the ego poses of the sweeps, sized :data:`EGO_SIZE`.

    Args:
        arr: the track arrays.
        grid: ``(S,)`` grid step of each sweep.
        r_pose: ``(S, 3, 3)`` ego rotation (city <- ego) per sweep.
        t_pose: ``(S, 3)`` ego translation per sweep.
    """
    arr.position[0, grid] = t_pose[:, :2]
    arr.heading[0, grid] = np.arctan2(r_pose[:, 1, 0], r_pose[:, 0, 0])
    arr.size[0, grid] = EGO_SIZE
    arr.valid[0, grid] = True


def _city_of(map_path: Path) -> str:
    """The city in a map file name ``log_map_archive_<log>____<CITY>_city_<id>.json``, or ""."""
    stem = map_path.stem
    return stem.split("____")[-1].split("_city_")[0] if "____" in stem else ""
