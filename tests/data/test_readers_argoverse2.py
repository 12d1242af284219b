"""Argoverse 2 readers: the forecasting scenario and the three annotated sensor logs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
import shapely
from shapely.geometry import Polygon

from ontrack.data.errors import DataFormatError
from ontrack.data.readers.argoverse2 import (
    find_log_files,
    find_scenario_files,
    read_av2_log,
    read_av2_map,
    read_av2_scenario,
)
from ontrack.data.scene import OBJECT_TYPES, Scene

# ------------------------------------------------------------------------------ scenario


def test_scenario_counts(av2_scenario: Scene, av2_scenario_dir: Path) -> None:
    s = av2_scenario
    parquet, _ = find_scenario_files(av2_scenario_dir)
    table = pq.read_table(parquet).to_pandas()
    assert s.tracks.num_steps == 110
    assert s.tracks.num_agents == 58 == table.track_id.nunique()
    assert s.current_index == 49
    assert np.allclose(np.diff(s.timestamps), 0.1)
    assert s.source == "av2" and s.map_name == "austin"
    ids = [s.tracks.ids[i] for i in s.target_indices]
    assert ids[0] == table.focal_track_id.iloc[0]
    scored = set(table[table.object_category == 2].track_id)
    assert set(ids[1:]) == scored and len(ids) == 2
    assert s.sdc_index is not None and s.tracks.ids[s.sdc_index] == "AV"
    assert int(s.tracks.valid.sum()) == len(table)
    assert set(s.tracks.object_type) <= set(OBJECT_TYPES)
    for t in s.target_indices:
        assert s.tracks.valid[t].all()
    # map: 2 drivable areas, 71 lane segments (34 vehicle + 37 bike), 6 crossings
    assert s.attributes["num_drivable_polygons"] == 2
    assert len(s.map.centerlines) == 34
    assert s.attributes["ignored_map_features"] == {"BIKE lane": 37}
    assert len(s.map.crosswalks) == 6
    assert s.map.centerline_is_connector.sum() == 16
    assert s.attributes["size_is_nominal"]


def test_scenario_backends_agree(av2_scenario: Scene, av2_scenario_dir: Path) -> None:
    plain = read_av2_scenario(av2_scenario_dir, backend="plain")
    a, b = av2_scenario, plain
    assert a.tracks.ids == b.tracks.ids
    assert np.array_equal(a.tracks.valid, b.tracks.valid)
    for name in ("position", "heading", "velocity", "size"):
        assert np.allclose(getattr(a.tracks, name), getattr(b.tracks, name))
    assert np.allclose(a.timestamps, b.timestamps)
    assert np.array_equal(a.target_indices, b.target_indices)
    assert len(a.map.drivable_rings) == len(b.map.drivable_rings)
    for ra, rb in zip(a.map.drivable_rings, b.map.drivable_rings, strict=True):
        assert np.allclose(ra, rb)
    for ca, cb in zip(a.map.centerlines, b.map.centerlines, strict=True):
        assert np.allclose(ca, cb)


def test_scenario_drivable_is_union(
    av2_scenario: Scene, av2_scenario_dir: Path, oracle: dict[str, Any]
) -> None:
    _, map_json = find_scenario_files(av2_scenario_dir)
    union = oracle["av2_json_union"](map_json)
    rng = np.random.default_rng(0)
    lo, hi = np.array(union.bounds[:2]), np.array(union.bounds[2:])
    probe = lo + rng.random((20000, 2)) * (hi - lo)
    truth = shapely.contains_xy(union, probe[:, 0], probe[:, 1])
    ours = oracle["even_odd_contains"](av2_scenario.map.drivable_rings, probe)
    assert (ours == truth).mean() > 0.9995


def test_scenario_target_futures_on_drivable(
    av2_scenario: Scene, av2_scenario_dir: Path, oracle: dict[str, Any]
) -> None:
    s = av2_scenario
    _, map_json = find_scenario_files(av2_scenario_dir)
    union = oracle["av2_json_union"](map_json)
    assert s.current_index is not None
    pts = []
    for t in s.target_indices:
        fut = slice(s.current_index + 1, None)
        pts.append(s.tracks.position[t, fut][s.tracks.valid[t, fut]])
    p = np.concatenate(pts)
    assert len(p) == 120
    frac_union = shapely.contains_xy(union, p[:, 0], p[:, 1]).mean()
    frac_rings = oracle["even_odd_contains"](s.map.drivable_rings, p).mean()
    print(
        f"AV2 scenario: target futures on drivable {frac_rings:.4f} (union oracle {frac_union:.4f})"
    )
    assert frac_rings >= 0.99 and frac_union >= 0.99


def test_scenario_centerlines_from_json(av2_scenario: Scene, av2_scenario_dir: Path) -> None:
    _, map_json = find_scenario_files(av2_scenario_dir)
    raw = json.loads(map_json.read_text())
    vehicle = [ls for ls in raw["lane_segments"].values() if ls["lane_type"] in ("VEHICLE", "BUS")]
    assert av2_scenario.attributes["centerlines_derived"] == 0
    ours = sorted(tuple(np.round(c[0, :2], 3)) for c in av2_scenario.map.centerlines)
    theirs = sorted(
        (round(ls["centerline"][0]["x"], 3), round(ls["centerline"][0]["y"], 3)) for ls in vehicle
    )
    assert ours == theirs
    for cl in av2_scenario.map.centerlines:
        d = np.diff(cl[:, :2], axis=0)
        assert np.allclose(np.angle(np.exp(1j * (cl[:-1, 2] - np.arctan2(d[:, 1], d[:, 0])))), 0)


@pytest.mark.parametrize("column", ["position_x", "track_id", "timestep", "focal_track_id"])
def test_scenario_missing_column(tmp_path: Path, av2_scenario_dir: Path, column: str) -> None:
    parquet, map_json = find_scenario_files(av2_scenario_dir)
    table = pq.read_table(parquet)
    bad = tmp_path / parquet.name
    pq.write_table(table.drop_columns([column]), bad)
    shutil.copy(map_json, tmp_path / map_json.name)
    for backend in ("plain", "av2"):
        with pytest.raises(DataFormatError) as err:
            read_av2_scenario(tmp_path, backend=backend)  # type: ignore[arg-type]
        assert err.value.field == column
        assert str(err.value).startswith(f"{bad}: field '{column}'")


def test_scenario_nan_state_invalidates_the_step(tmp_path: Path, av2_scenario_dir: Path) -> None:
    parquet, map_json = find_scenario_files(av2_scenario_dir)
    table = pq.read_table(parquet)
    row = 7
    x = table.column("position_x").to_numpy().copy()
    x[row] = np.nan
    bad = table.set_column(table.schema.get_field_index("position_x"), "position_x", pa.array(x))
    pq.write_table(bad, tmp_path / parquet.name)
    shutil.copy(map_json, tmp_path / map_json.name)
    clean = read_av2_scenario(av2_scenario_dir, backend="plain")
    got = read_av2_scenario(tmp_path, backend="plain")
    agent = clean.tracks.ids.index(str(table.column("track_id")[row]))
    step = table.column("timestep")[row].as_py()
    assert clean.tracks.valid[agent, step] and not got.tracks.valid[agent, step]
    assert got.attributes["repairs"] == {"nan_state": 1}
    for name in ("position", "heading", "velocity"):
        arr = getattr(got.tracks, name)
        assert np.all(arr[agent, step] == 0.0), name
        keep = np.ones(clean.tracks.valid.shape, dtype=bool)
        keep[agent, step] = False
        assert np.array_equal(arr[keep], getattr(clean.tracks, name)[keep]), name
    expected_valid = clean.tracks.valid.copy()
    expected_valid[agent, step] = False
    assert np.array_equal(got.tracks.valid, expected_valid)


def test_scenario_corrupt_parquet(tmp_path: Path, av2_scenario_dir: Path) -> None:
    parquet, map_json = find_scenario_files(av2_scenario_dir)
    (tmp_path / parquet.name).write_bytes(parquet.read_bytes()[:1000])
    shutil.copy(map_json, tmp_path / map_json.name)
    with pytest.raises(DataFormatError, match="field '<file>': expected a parquet file"):
        read_av2_scenario(tmp_path)


def test_map_without_drivable_areas(tmp_path: Path, av2_scenario_dir: Path) -> None:
    _, map_json = find_scenario_files(av2_scenario_dir)
    raw = json.loads(map_json.read_text())
    for variant in ("missing", "empty"):
        data = dict(raw)
        if variant == "missing":
            del data["drivable_areas"]
        else:
            data["drivable_areas"] = {}
        bad = tmp_path / f"log_map_archive_{variant}.json"
        bad.write_text(json.dumps(data))
        for backend in ("plain", "av2"):
            with pytest.raises(DataFormatError) as err:
                read_av2_map(bad, backend=backend)  # type: ignore[arg-type]
            assert err.value.field == "drivable_areas"
            assert str(err.value).startswith(f"{bad}: field 'drivable_areas'")


# ----------------------------------------------------------------------------------- logs


def test_logs_counts(av2_logs: list[Scene], av2_log_dirs: list[Path]) -> None:
    assert len(av2_logs) == 3
    for s, d in zip(av2_logs, av2_log_dirs, strict=True):
        ann_path, _, _ = find_log_files(d)
        ann = feather.read_table(ann_path).to_pandas()
        has_ego = (ann.category == "EGO_VEHICLE").any()
        assert s.attributes["ego_from_annotations"] == has_ego
        assert s.tracks.num_agents == ann.track_uuid.nunique() + (0 if has_ego else 1)
        assert 114 <= ann.track_uuid.nunique() <= 146
        assert s.tracks.num_steps == 156  # ~15.5 s at 10 Hz
        assert np.allclose(np.diff(s.timestamps), 0.1)
        # every annotated cuboid is on the grid, each once
        assert int(s.tracks.valid.sum()) == len(ann) + (0 if has_ego else 156)
        ts = s.attributes["timestamp_ns"]
        assert (np.abs(np.diff(ts) - 1e8) < 5e6).all()  # sweeps within 5 ms of the grid
        assert s.sdc_index is not None and s.tracks.valid[s.sdc_index].all()
        assert len(s.target_indices) == 0 and s.current_index is None
        assert s.attributes["centerlines_derived"] == len(s.map.centerlines) > 100
        assert s.map_name == "PIT"


def test_logs_city_frame_against_av2_se3(av2_logs: list[Scene], av2_log_dirs: list[Path]) -> None:
    """Independent transform through av2's SE3 and quaternion utilities."""
    from av2.geometry.geometry import quat_to_mat
    from av2.geometry.se3 import SE3

    for s, d in zip(av2_logs, av2_log_dirs, strict=True):
        ann_path, pose_path, _ = find_log_files(d)
        ann = feather.read_table(ann_path).to_pandas().sample(200, random_state=0)
        poses = feather.read_table(pose_path).to_pandas().set_index("timestamp_ns")
        step_of = {int(t): k for k, t in enumerate(s.attributes["timestamp_ns"])}
        for row in ann.itertuples():
            p = poses.loc[row.timestamp_ns]
            city_ego = SE3(
                rotation=quat_to_mat(np.array([p.qw, p.qx, p.qy, p.qz])),
                translation=np.array([p.tx_m, p.ty_m, p.tz_m]),
            )
            ego_obj = SE3(
                rotation=quat_to_mat(np.array([row.qw, row.qx, row.qy, row.qz])),
                translation=np.array([row.tx_m, row.ty_m, row.tz_m]),
            )
            city_obj = city_ego.compose(ego_obj)
            i = s.tracks.ids.index(row.track_uuid)
            k = step_of[int(row.timestamp_ns)]
            assert np.allclose(s.tracks.position[i, k], city_obj.translation[:2], atol=1e-6)
            yaw = np.arctan2(city_obj.rotation[1, 0], city_obj.rotation[0, 0])
            assert np.angle(np.exp(1j * (s.tracks.heading[i, k] - yaw))) == pytest.approx(
                0, abs=1e-9
            )


def test_logs_heading_follows_motion(av2_logs: list[Scene]) -> None:
    errs = []
    for s in av2_logs:
        tr = s.tracks
        dp = np.diff(tr.position, axis=1)
        veh = np.array([t == "VEHICLE" for t in tr.object_type])[:, None]
        m = veh & tr.valid[:, 1:] & tr.valid[:, :-1] & (np.linalg.norm(dp, axis=-1) > 0.5)
        yaw = np.arctan2(dp[..., 1], dp[..., 0])
        errs.append(np.abs(np.angle(np.exp(1j * (yaw - tr.heading[:, :-1]))))[m])
    e = np.concatenate(errs)
    assert len(e) > 3000
    assert np.degrees(np.median(e)) < 5.0
    assert (e > np.pi / 2).mean() < 0.005


def test_logs_ego_and_moving_vehicles_on_drivable(
    av2_logs: list[Scene], av2_log_dirs: list[Path], oracle: dict[str, Any]
) -> None:
    """README: every ego pose lies on the drivable area. Moving vehicles: >= 97% of positions
    within the map's coverage (10 m of a mapped lane centreline, any lane type); far-away tracks
    run off the edge of the log's map crop, which is not a reader error (all positions are
    reported too)."""
    inside = total = inside_all = total_all = 0
    for s, d in zip(av2_logs, av2_log_dirs, strict=True):
        _, _, map_json = find_log_files(d)
        union = oracle["av2_json_union"](map_json)
        e = s.tracks.position[s.sdc_index]
        assert shapely.contains_xy(union, e[:, 0], e[:, 1]).all()
        assert oracle["even_odd_contains"](s.map.drivable_rings, e).all()
        raw = json.loads(map_json.read_text())
        bounds = []
        for ls in raw["lane_segments"].values():
            for side in ("left_lane_boundary", "right_lane_boundary"):
                bounds.append([[q["x"], q["y"]] for q in ls[side]])
        coverage = shapely.MultiLineString(bounds)
        m = oracle["moving_vehicle_mask"](s)
        p = s.tracks.position[m]
        ok = shapely.contains_xy(union, p[:, 0], p[:, 1])
        covered = shapely.distance(coverage, shapely.points(p)) <= 10.0
        inside += int(ok[covered].sum())
        total += int(covered.sum())
        inside_all += int(ok.sum())
        total_all += len(p)
    frac, frac_all = inside / total, inside_all / total_all
    print(
        f"AV2 logs: moving vehicles on drivable {frac:.4f} of {total} positions in map coverage; "
        f"{frac_all:.4f} of all {total_all}"
    )
    assert frac >= 0.97
    assert frac_all >= 0.94


def test_logs_derived_centerlines_inside_lanes(
    av2_logs: list[Scene], av2_log_dirs: list[Path]
) -> None:
    for s, d in zip(av2_logs, av2_log_dirs, strict=True):
        _, _, map_json = find_log_files(d)
        raw = json.loads(map_json.read_text())
        lanes = [
            ls for ls in raw["lane_segments"].values() if ls["lane_type"] in ("VEHICLE", "BUS")
        ]
        assert len(lanes) == len(s.map.centerlines)
        inside = total = 0
        conn = s.map.centerline_is_connector
        for ls, cl, is_conn in zip(lanes, s.map.centerlines, conn, strict=True):
            left = np.array([[q["x"], q["y"]] for q in ls["left_lane_boundary"]])
            right = np.array([[q["x"], q["y"]] for q in ls["right_lane_boundary"]])
            lane = Polygon(np.concatenate([left, right[::-1]])).buffer(0.05)
            inside += int(shapely.contains_xy(lane, cl[:, 0], cl[:, 1]).sum())
            total += len(cl)
            assert np.allclose(cl[0, :2], (left[0] + right[0]) / 2)
            assert np.allclose(cl[-1, :2], (left[-1] + right[-1]) / 2)
            steps = np.linalg.norm(np.diff(cl[:, :2], axis=0), axis=1)
            assert steps.max() <= 1.5
            assert bool(ls["is_intersection"]) == bool(is_conn)
        assert inside / total >= 0.99


def test_log_map_without_drivable_areas(tmp_path: Path, av2_log_dirs: list[Path]) -> None:
    src = av2_log_dirs[0]
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    _, _, map_json = find_log_files(dst)
    raw = json.loads(map_json.read_text())
    del raw["drivable_areas"]
    map_json.write_text(json.dumps(raw))
    with pytest.raises(DataFormatError) as err:
        read_av2_log(dst)
    assert err.value.field == "drivable_areas"
    assert str(map_json) in str(err.value)


def test_log_missing_annotation_column(tmp_path: Path, av2_log_dirs: list[Path]) -> None:
    src = av2_log_dirs[1]
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    ann_path, _, _ = find_log_files(dst)
    table = feather.read_table(ann_path)
    feather.write_feather(table.drop_columns(["qz"]), ann_path)
    with pytest.raises(DataFormatError, match=r"field 'qz': expected the column to be present"):
        read_av2_log(dst)
