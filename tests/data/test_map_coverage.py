"""Targets without map coverage get no map metric and no map loss, and are counted.

Real data: the Argoverse 2 sensor logs of ``ONTRACK_SAMPLE_DATA``, where a few windows lie far
outside the log's lane map. Which windows those are is decided here from the raw map JSON with
shapely alone (lane polygons from the lane boundaries, the drivable-area polygons), not with
ontrack's map code.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely

from ontrack.cli import main
from ontrack.data.batch import MAP_COVERAGE_DISTANCE, NO_MAP_COVERAGE
from ontrack.data.samples import AgentSample, collate_samples, to_world
from ontrack.data.sources import LoadedSamples, load_samples


@pytest.fixture(scope="module")
def logs(sample_data: Path) -> Path:
    return sample_data / "argoverse2" / "logs"


@pytest.fixture(scope="module")
def loaded(logs: Path) -> LoadedSamples:
    return load_samples(logs)


def map_geometry(log_dir: Path) -> tuple[shapely.Geometry, shapely.Geometry]:
    """(vehicle and bus lane polygons, drivable area) of a log's map JSON, with shapely only."""
    (path,) = (log_dir / "map").glob("log_map_archive_*.json")
    raw = json.loads(path.read_text())

    def xy(points: list[dict[str, float]]) -> list[tuple[float, float]]:
        return [(p["x"], p["y"]) for p in points]

    lanes = [
        shapely.Polygon(xy(ls["left_lane_boundary"]) + xy(ls["right_lane_boundary"])[::-1])
        for ls in raw["lane_segments"].values()
        if ls["lane_type"] in ("VEHICLE", "BUS")
    ]
    areas = [shapely.Polygon(xy(d["area_boundary"])) for d in raw["drivable_areas"].values()]
    return (
        shapely.unary_union([shapely.make_valid(p) for p in lanes]),
        shapely.unary_union([shapely.make_valid(p) for p in areas]),
    )


def uncovered_windows(logs: Path, windows: list[tuple[str, str, np.ndarray]]) -> set[str]:
    """The ``(sample_id, log id, world position)`` windows without map coverage, by shapely."""
    geometry = {d.name: map_geometry(d) for d in logs.iterdir() if d.is_dir()}
    out = set()
    for sample_id, log, origin in windows:
        if log not in geometry:
            continue
        lanes, area = geometry[log]
        here = shapely.Point(*origin)  # the target's current world position
        # a centreline lies inside its lane polygon, at most a half lane width (< 3 m) from
        # the polygon's edge: on these logs the distances are < 7 m or > 70 m, far from 20 m
        if (
            lanes.distance(here) > MAP_COVERAGE_DISTANCE
            or area.distance(here) > MAP_COVERAGE_DISTANCE
        ):
            out.add(sample_id)
    return out


def _uncovered_by_oracle(logs: Path, samples: list[AgentSample]) -> set[str]:
    return uncovered_windows(logs, [(s.sample_id, s.scenario_id, s.origin) for s in samples])


def test_the_windows_far_from_any_lane_have_no_map_coverage(
    logs: Path, loaded: LoadedSamples
) -> None:
    expected = _uncovered_by_oracle(logs, loaded.samples)
    assert len(expected) == 5 and len(loaded.samples) == 349
    got = {s.sample_id for s in loaded.samples if not s.extras["map_coverage"]}
    assert got == expected
    assert loaded.map_undefined == {NO_MAP_COVERAGE: 5}
    batch = collate_samples(loaded.samples)
    uncovered = np.array([s.sample_id in expected for s in loaded.samples])
    np.testing.assert_array_equal(batch.map_target.numpy(), ~uncovered)
    mask = batch.map_target_mask()  # the one mask of map metrics and auxiliary losses
    assert mask is not None and int((~mask).sum()) == 5


def _ground_truth_predictions(samples: list[AgentSample], path: Path) -> Path:
    """One mode per sample: the ground truth itself, in the AV2 submission layout."""
    rows: dict[str, list[object]] = {
        "scenario_id": [],
        "track_id": [],
        "probability": [],
        "predicted_trajectory_x": [],
        "predicted_trajectory_y": [],
        "sample_id": [],
    }
    for s in samples:
        world = to_world(s.future.astype(np.float64), s.origin, np.asarray(s.yaw))
        rows["scenario_id"].append(s.scenario_id)
        rows["track_id"].append(s.track_id)
        rows["probability"].append(1.0)
        rows["predicted_trajectory_x"].append(world[:, 0].tolist())
        rows["predicted_trajectory_y"].append(world[:, 1].tolist())
        rows["sample_id"].append(s.sample_id)
    pq.write_table(pa.table(rows), path)
    return path


def test_evaluation_leaves_map_metrics_undefined_and_counts_them(
    logs: Path, loaded: LoadedSamples, tmp_path: Path
) -> None:
    from ontrack.evaluate.run import evaluate_predictions

    expected = _uncovered_by_oracle(logs, loaded.samples)
    predictions = _ground_truth_predictions(loaded.samples, tmp_path / "gt.parquet")
    summary = evaluate_predictions(predictions, str(logs), tmp_path / "eval").to_dict()
    assert summary["counts"]["map_undefined"] == {NO_MAP_COVERAGE: 5}
    table = pq.read_table(tmp_path / "eval" / "per_sample.parquet").to_pydict()
    for i, sid in enumerate(table["sample_id"]):
        far = sid in expected
        for metric in ("offroad", "direction"):
            assert math.isnan(table[metric][i]) == far, (sid, metric)
        assert table["min_ade"][i] == pytest.approx(0.0, abs=1e-3)  # accuracy is still scored
    assert summary["metrics"]["offroad"]["count"] == 349 - 5
    assert summary["metrics"]["min_ade"]["count"] == 349


def test_evaluate_with_no_sample_is_an_error(
    loaded: LoadedSamples, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    predictions = _ground_truth_predictions(loaded.samples[:3], tmp_path / "gt.parquet")
    empty = tmp_path / "empty"
    empty.mkdir()
    for data in ("synthetic:0:1", str(empty)):
        out = tmp_path / f"eval-{len(data)}"
        argv = ["evaluate", "--predictions", str(predictions), "--data", data, "--out", str(out)]
        assert main(argv) == 2
        (err,) = capsys.readouterr().err.strip().splitlines()
        assert data in err and "Traceback" not in err
        assert not out.exists() or not any(out.iterdir())
