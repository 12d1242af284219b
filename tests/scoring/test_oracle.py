"""Predictions from elsewhere are scored exactly: av2's metrics and shapely as oracles.

Constant-velocity predictions (6 modes) for the exported samples of every real source are
written from the exported Parquet (world frame), in the Argoverse 2 submission format and in the
nuScenes prediction-challenge JSON, scored by ``ontrack evaluate --predictions`` and compared per
sample with ``av2.datasets.motion_forecasting.eval.metrics`` (minADE, minFDE, brier-minFDE, to
1e-5) and with a shapely signed distance to the sample's drivable area (or, for Waymo, to its
oriented road edges) read straight from the files (Offroad, to 1e-3).
"""

from __future__ import annotations

import functools
import json
import math
import pickle
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely
from av2.datasets.motion_forecasting.eval import metrics as av2_metrics
from shapely.geometry import Polygon, box, shape
from shapely.geometry.base import BaseGeometry

from ontrack.evaluate import evaluate_predictions
from tests.prediction_writers import constant_velocity, probabilities, write_av2, write_nuscenes
from tests.real_maps import nuscenes_sample_area, oracle_signed_distance, waymo_road_edges

MAP_RADIUS = 200.0  # SampleConfig.map_radius: the samples' crop
MARGIN = 0.5  # the offroad metric's margin
_NUSCENES_MAPS = {
    "boston-seaport": "boston",
    "singapore-onenorth": "onenorth",
    "singapore-hollandvillage": "holland_village",
}


@functools.cache
def _geometry(root: Path, dataset: str, scenario_id: str, map_name: str) -> BaseGeometry:
    """The drivable area of a sample's scene, world frame, read without ontrack.data."""
    if dataset == "nuscenes" and re.match(r"^scene-\d+_", scenario_id):
        (path,) = (root / "nuscenes-prediction-samples").glob(f"nuscenes_*/*{scenario_id}.pkl")
        return nuscenes_sample_area(path).geometry
    if dataset == "nuscenes":
        name = _NUSCENES_MAPS[map_name]
        data = json.loads(
            (root / "nuscenes-drivable-area" / f"{name}_drivable_area.json").read_text()
        )
        return shape(data).buffer(0)
    (path,) = (root / "argoverse2").glob(f"**/{scenario_id}/**/log_map_archive_*.json")
    areas = json.loads(path.read_text())["drivable_areas"].values()
    polygons = [Polygon([[p["x"], p["y"]] for p in a["area_boundary"]]).buffer(0) for a in areas]
    return shapely.unary_union(polygons)


@functools.cache
def _waymo_edges(root: Path, scenario_id: str) -> list[np.ndarray]:
    """The oriented road edges of a Waymo scene, world frame, read with plain pickle."""
    for path in sorted((root / "waymo-scenarionet").glob("*.pkl")):
        with path.open("rb") as f:
            scenario = pickle.load(f)
        if str(scenario["id"]) == scenario_id or scenario_id in path.name:
            return waymo_road_edges(scenario)
    raise AssertionError(f"no Waymo scenario {scenario_id} under {root}")


def _signed_distance(geometry: BaseGeometry, origin: np.ndarray, points: np.ndarray) -> np.ndarray:
    half = MAP_RADIUS + 60.0
    clipped = shapely.intersection(
        geometry, box(origin[0] - half, origin[1] - half, origin[0] + half, origin[1] + half)
    )
    flat = points.reshape(-1, 2)
    d = shapely.distance(clipped.boundary, shapely.points(flat))
    inside = shapely.contains_xy(clipped, flat[:, 0], flat[:, 1])
    return np.where(inside, -d, d).reshape(points.shape[:-1])


def _scored_modes(modes: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The modes a prediction file's sample is scored with, by the documented rule.

    Exact copies (same trajectory and probability) count once; the modes go in probability
    order (descending), ties by the trajectories compared point by point; probabilities that
    no longer sum to 1 are renormalised. Constant velocity makes copies for a stopped target
    (every mode of speed factor != 0 at its last position). Returns the modes ``(K, T, 2)``,
    their probabilities and the number of copies left out.
    """
    order = sorted(range(len(prob)), key=lambda m: (-prob[m], *modes[m].ravel().tolist()))
    kept = [
        m
        for k, m in enumerate(order)
        if k == 0
        or not (prob[m] == prob[order[k - 1]] and np.array_equal(modes[m], modes[order[k - 1]]))
    ]
    p = prob[kept]
    if abs(p.sum() - 1.0) > 1e-5:
        p = p / p.sum()
    return modes[kept], p, len(prob) - len(kept)


def _copies(pred: np.ndarray) -> tuple[int, int]:
    """Exact copies over all samples, and samples whose probabilities are renormalised."""
    left_out = [_scored_modes(p, probabilities())[2] for p in pred]
    return sum(left_out), sum(n > 0 for n in left_out)


def _check(
    root: Path,
    export: pa.Table,
    pred: np.ndarray,
    per_sample: pa.Table,
    gt_steps: np.ndarray,
) -> int:
    """Compare every sample with the oracles; returns how many were compared."""
    from tests.data.test_map_coverage import uncovered_windows

    rows = {sid: i for i, sid in enumerate(per_sample.column("sample_id").to_pylist())}
    # targets without map coverage have no map metric; which they are is decided with shapely
    # from the raw Argoverse 2 log maps (the only source with such windows)
    uncovered = uncovered_windows(
        root / "argoverse2" / "logs",
        [
            (sid, scen, np.array([ox, oy]))
            for sid, scen, ox, oy in zip(
                export.column("sample_id").to_pylist(),
                export.column("scenario_id").to_pylist(),
                export.column("origin_x").to_pylist(),
                export.column("origin_y").to_pylist(),
                strict=True,
            )
        ],
    )
    cols = {
        name: per_sample.column(name).to_pylist()
        for name in ("min_ade", "min_fde", "brier_min_fde", "offroad", "offroad_per_mode")
    }
    fx, fy = export.column("future_x").to_pylist(), export.column("future_y").to_pylist()
    fv = export.column("future_valid").to_pylist()
    compared = 0
    for i, sid in enumerate(export.column("sample_id").to_pylist()):
        r = rows[sid]
        modes, prob, _ = _scored_modes(pred[i], probabilities())
        gt = np.stack([np.asarray(fx[i]), np.asarray(fy[i])], -1)[gt_steps]
        # av2's metrics know no mask: give them the valid steps only (Waymo futures have gaps);
        # the final displacement is then the one at the last valid step, as ours is
        valid = np.asarray(fv[i], dtype=bool)[gt_steps]
        ade = av2_metrics.compute_ade(modes[:, valid], gt[valid])
        fde = av2_metrics.compute_fde(modes[:, valid], gt[valid])
        brier = av2_metrics.compute_brier_fde(modes[:, valid], gt[valid], prob)
        best = int(np.argmin(fde))
        assert cols["min_ade"][r] == pytest.approx(ade.min(), abs=1e-5), sid
        assert cols["min_fde"][r] == pytest.approx(fde.min(), abs=1e-5), sid
        assert cols["brier_min_fde"][r] == pytest.approx(brier[best], abs=1e-5), sid

        if sid in uncovered:
            assert math.isnan(cols["offroad"][r]), sid
            assert all(math.isnan(v) for v in cols["offroad_per_mode"][r]), sid
            compared += 1
            continue
        if export.column("target_type")[i].as_py() != "VEHICLE":
            # map metrics describe vehicles: a pedestrian on the pavement is not off road
            assert math.isnan(cols["offroad"][r]), sid
            assert all(math.isnan(v) for v in cols["offroad_per_mode"][r]), sid
            compared += 1
            continue
        origin = np.array(
            [export.column("origin_x")[i].as_py(), export.column("origin_y")[i].as_py()]
        )
        dataset = export.column("dataset")[i].as_py()
        scenario_id = export.column("scenario_id")[i].as_py()
        if dataset == "waymo":
            flat = modes.reshape(-1, 2)
            phi = oracle_signed_distance(flat, _waymo_edges(root, scenario_id))
            phi = phi.reshape(modes.shape[:-1])
        else:
            map_name = export.column("map_name")[i].as_py()
            phi = _signed_distance(_geometry(root, dataset, scenario_id, map_name), origin, modes)
        # the sample's area is cropped to MAP_RADIUS: exact where |p - origin| + |phi| <= radius
        reach = np.hypot(*(modes - origin).transpose(2, 0, 1)) + np.abs(phi)
        assert (reach <= MAP_RADIUS).all(), sid
        per_mode = np.maximum(phi + MARGIN, 0.0).sum(-1)
        np.testing.assert_allclose(cols["offroad_per_mode"][r], per_mode, atol=1e-3, err_msg=sid)
        assert cols["offroad"][r] == pytest.approx(per_mode.mean(), abs=1e-3), sid
        compared += 1
    return compared


@pytest.mark.slow
def test_av2_submission_of_every_real_source_matches_av2_and_shapely(
    sample_data: Path, real_export: Path, tmp_path: Path
) -> None:
    export = pq.read_table(real_export)
    assert set(export.column("dataset").to_pylist()) == {"nuscenes", "av2", "waymo"}
    pred = constant_velocity(export)
    path = write_av2(export, pred, tmp_path / "submission.parquet")
    summary = evaluate_predictions(path, str(sample_data), tmp_path / "eval").to_dict()
    counts = summary["counts"]
    assert counts["predictions_matched"] == counts["samples"] == export.num_rows
    assert counts["samples_without_prediction"] == counts["predictions_without_sample"] == {}
    copies, renormalised = _copies(pred)
    assert copies > 0  # stopped targets: the rule is exercised on real data
    assert counts["malformed"] == {"duplicate row": copies}
    assert counts["normalised_probabilities"] == renormalised
    per_sample = pq.read_table(tmp_path / "eval" / "per_sample.parquet")
    assert _check(sample_data, export, pred, per_sample, np.arange(60)) == export.num_rows
    # Waymo's tracks_to_predict holds a pedestrian, and 5 Argoverse 2 log windows lie far from
    # any lane: scored for accuracy, left out of the map metrics, and the counts say so
    types = export.column("target_type").to_pylist()
    assert types.count("PEDESTRIAN") >= 1
    uncovered = counts["map_undefined"].get("no_map_coverage", 0)
    assert uncovered == 5
    assert summary["metrics"]["min_ade"]["count"] == export.num_rows
    assert summary["metrics"]["offroad"]["count"] == types.count("VEHICLE") - uncovered


def test_nuscenes_json_at_2hz_matches_av2_and_shapely(
    sample_data: Path, nuscenes_export: Path, tmp_path: Path
) -> None:
    export = pq.read_table(nuscenes_export)
    # the challenge's 12 points at 2 Hz over 6 s, keyed by instance and sample tokens
    pred = constant_velocity(export, steps=12)
    path = write_nuscenes(export, pred, tmp_path / "submission.json")
    summary = evaluate_predictions(
        path, str(sample_data / "nuscenes-prediction-samples"), tmp_path / "eval"
    ).to_dict()
    assert summary["counts"]["predictions_matched"] == export.num_rows == 43
    assert summary["settings"]["prediction_steps"] == 12
    per_sample = pq.read_table(tmp_path / "eval" / "per_sample.parquet")
    keyframes = np.arange(1, 13) * 5 - 1  # 0.5 s, 1.0 s, ..., 6.0 s of the 10 Hz ground truth
    assert _check(sample_data, export, pred, per_sample, keyframes) == 43


def test_nuscenes_json_at_10hz_equals_the_av2_parquet(
    sample_data: Path, nuscenes_export: Path, tmp_path: Path
) -> None:
    export = pq.read_table(nuscenes_export)
    pred = constant_velocity(export)
    data = str(sample_data / "nuscenes-prediction-samples")
    evaluate_predictions(write_nuscenes(export, pred, tmp_path / "p.json"), data, tmp_path / "a")
    evaluate_predictions(
        write_av2(export, pred, tmp_path / "p.parquet", sample_id=False), data, tmp_path / "b"
    )
    a = pq.read_table(tmp_path / "a" / "per_sample.parquet")
    b = pq.read_table(tmp_path / "b" / "per_sample.parquet")
    assert a.to_pandas().equals(b.to_pandas())  # NaN == NaN here
    assert _check(sample_data, export, pred, a, np.arange(60)) == 43
