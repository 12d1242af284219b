"""Accuracy and map-compliance metrics: hand-computed values, masks, registry, aggregation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ontrack import Centerlines, DrivableArea
from ontrack.metrics import (
    MAP_METRICS,
    METRICS,
    MinADE,
    TrajectoryMetrics,
    brier_min_fde,
    compute_metrics,
    min_ade,
    min_fde,
    miss_rate,
)
from tests.real_maps import load_nuscenes_sample, nuscenes_sample_files


def _straight(offset_y: float, steps: int = 10) -> torch.Tensor:
    xs = torch.arange(1, steps + 1, dtype=torch.float64)
    return torch.stack([xs, torch.full_like(xs, offset_y)], -1)


def test_accuracy_metrics_hand_computed() -> None:
    gt = _straight(0.0).unsqueeze(0)
    pred = torch.stack([_straight(1.0), _straight(-3.0)]).unsqueeze(0)
    assert min_ade(pred, gt).item() == pytest.approx(1.0)
    assert min_fde(pred, gt).item() == pytest.approx(1.0)
    assert miss_rate(pred, gt, 2.0).item() == 0.0
    assert miss_rate(pred, gt, 0.5).item() == 1.0
    prob = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    assert brier_min_fde(pred, gt, prob).item() == pytest.approx(1.0 + 0.25)


def test_miss_rate_variants_differ_on_a_detour() -> None:
    gt = _straight(0.0).unsqueeze(0)
    detour = _straight(0.0)
    detour[4, 1] = 3.0  # 3 m off in the middle, exact at the end
    pred = detour.view(1, 1, 10, 2)
    assert miss_rate(pred, gt, variant="final").item() == 0.0
    assert miss_rate(pred, gt, variant="max").item() == 1.0


def test_masks_pick_the_last_valid_step_and_modes() -> None:
    gt = _straight(0.0).unsqueeze(0)
    pred = torch.stack([_straight(1.0), _straight(0.0)]).unsqueeze(0)
    pred[0, 0, 5:] += 10.0  # mode 0 diverges after step 5
    gt_valid = torch.zeros(1, 10, dtype=torch.bool)
    gt_valid[0, :5] = True
    modes = torch.tensor([[True, False]])
    assert min_fde(pred, gt, gt_valid, modes).item() == pytest.approx(1.0)
    assert min_ade(pred, gt, gt_valid).item() == pytest.approx(0.0)


def test_registry_validity_for_missing_ground_truth_steps() -> None:
    gt = torch.zeros(2, 4, 2, dtype=torch.float64)
    pred = torch.ones(2, 3, 4, 2, dtype=torch.float64)
    gt_valid = torch.tensor([[True] * 4, [False] * 4])
    results = compute_metrics(["min_ade", "min_fde"], pred, gt=gt, gt_valid=gt_valid)
    assert results["min_ade"].valid.tolist() == [True, False]
    assert results["min_ade"].value[0].item() == pytest.approx(2**0.5)
    with pytest.raises(ValueError, match="unknown metrics"):
        compute_metrics(["minade"], pred, gt=gt)
    with pytest.raises(ValueError, match="gt: required"):
        compute_metrics(["min_ade"], pred)
    with pytest.raises(ValueError, match="prob: required"):
        compute_metrics(["brier_min_fde"], pred, gt=gt)


def test_map_compliance_rates_on_a_square() -> None:
    area = DrivableArea.from_rings([[[[0, 0], [10, 0], [10, 10], [0, 10]]]], dtype=torch.float64)
    pred = torch.tensor(
        [[[[5.0, 5.0], [5.0, 6.0]], [[5.0, 5.0], [12.0, 5.0]]]], dtype=torch.float64
    )  # mode 1 leaves the road at its second point
    results = compute_metrics(
        ["offroad", "offroad_point_rate", "offroad_mode_rate"], pred, area=area
    )
    assert results["offroad_point_rate"].value.item() == pytest.approx(0.25)
    assert results["offroad_mode_rate"].value.item() == pytest.approx(0.5)
    assert results["offroad"].value.item() == pytest.approx((0.0 + 2.5) / 2)


def test_wrong_direction_rate() -> None:
    xs = np.arange(0.0, 50.0)
    lanes = Centerlines.from_polylines(
        [[np.stack([xs, np.zeros_like(xs)], 1)]], dtype=torch.float64
    )
    forward = _straight(0.0)
    backward = forward.flip(0)
    pred = torch.stack([forward, backward]).unsqueeze(0) + torch.tensor(
        [10.0, 0.0], dtype=torch.float64
    )
    results = compute_metrics(["wrong_direction_rate"], pred, centerlines=lanes)
    assert results["wrong_direction_rate"].value.item() == pytest.approx(0.5)


def test_metric_states_merge_like_one_process() -> None:
    """Sum/count states: two workers' merged state equals one worker seeing everything."""
    torch.manual_seed(0)
    gt = torch.randn(10, 6, 2, dtype=torch.float64).cumsum(1)
    pred = gt.unsqueeze(1) + torch.randn(10, 4, 6, 2, dtype=torch.float64)
    gt_valid = torch.rand(10, 6) > 0.2
    whole = TrajectoryMetrics(["min_ade", "min_fde", "miss_rate", "diversity"])
    whole.update(pred, gt=gt, gt_valid=gt_valid)
    first = TrajectoryMetrics(["min_ade", "min_fde", "miss_rate", "diversity"])
    second = TrajectoryMetrics(["min_ade", "min_fde", "miss_rate", "diversity"])
    first.update(pred[:3], gt=gt[:3], gt_valid=gt_valid[:3])
    second.update(pred[3:], gt=gt[3:], gt_valid=gt_valid[3:])
    first.merge_state(second)
    for name, value in whole.compute().items():
        torch.testing.assert_close(first.compute()[name], value)
    single = MinADE()
    single.update(pred, gt=gt, gt_valid=gt_valid)
    torch.testing.assert_close(single.compute(), whole.compute()["min_ade"])


def test_ground_truth_of_real_samples_is_on_road_and_with_traffic(sample_data: Path) -> None:
    """The recorded futures of the nuScenes targets, scored as a single-mode prediction."""
    rings, lanes, futures, starts = [], [], [], []
    for path in nuscenes_sample_files(sample_data):
        data = load_nuscenes_sample(path)
        feats = data["map_features"]
        rings.append(
            [np.asarray(f["polyline"])[:, :2] for k, f in feats.items() if k.startswith("boundary")]
        )
        lanes.append(
            [
                np.asarray(f["polyline"])[:, :2]
                for f in feats.values()
                if f["type"].startswith("LANE_SURFACE")
            ]
        )
        track = next(iter(data["metadata"]["tracks_to_predict"].values()))["track_id"]
        position = np.asarray(data["tracks"][track]["state"]["position"])[:, :2]
        current = data["length"] - 61
        futures.append(position[current + 1 :])
        starts.append(position[current])
    area = DrivableArea.from_rings(rings, dtype=torch.float64)
    centerlines = Centerlines.from_polylines(lanes, dtype=torch.float64)
    pred = torch.as_tensor(np.stack(futures)).unsqueeze(1)
    start = torch.as_tensor(np.stack(starts))
    results = compute_metrics(
        ["offroad_point_rate", "wrong_direction_rate", "direction"],
        pred,
        area=area,
        centerlines=centerlines,
        start=start,
    )
    assert results["offroad_point_rate"].value.max().item() == 0.0
    assert results["wrong_direction_rate"].value.mean().item() < 0.05
    assert set(METRICS) >= set(results)


def test_map_metrics_leave_out_targets_they_do_not_describe() -> None:
    """``map_valid`` False (a pedestrian target): no map metric, accuracy unchanged."""
    ring = [[[0, 0], [10, 0], [10, 10], [0, 10]]]
    area = DrivableArea.from_rings([ring, ring], dtype=torch.float64)
    xs = np.arange(-5.0, 20.0)
    lane = [np.stack([xs, np.full_like(xs, 5.0)], 1)]
    lanes = Centerlines.from_polylines([lane, lane], dtype=torch.float64)
    one = torch.tensor([[[5.0, 5.0], [8.0, 5.0]], [[5.0, 5.0], [12.0, 6.0]]], dtype=torch.float64)
    pred = torch.stack([one, one])  # two identical samples, each with a mode leaving the road
    gt = torch.tensor([[5.0, 5.0], [9.0, 5.0]], dtype=torch.float64).expand(2, 2, 2)
    prob = torch.full((2, 2), 0.5, dtype=torch.float64)
    inputs = dict(gt=gt, prob=prob, area=area, centerlines=lanes)
    map_names = set(MAP_METRICS)
    per_mode = ("offroad", "direction")
    everyone = compute_metrics(list(METRICS), pred, **inputs, per_mode=per_mode)
    results = compute_metrics(
        list(METRICS), pred, **inputs, map_valid=torch.tensor([True, False]), per_mode=per_mode
    )
    assert map_names < set(METRICS) and "min_ade" not in map_names
    for name in METRICS:
        value, valid = results[name]
        # the vehicle keeps exactly the values it has when every target counts
        torch.testing.assert_close(value[0], everyone[name].value[0])
        assert bool(valid[0])
        assert bool(valid[1]) == (name not in map_names), name
    assert float(everyone["offroad"].value[1]) > 0  # it would be scored off road otherwise
    for name in per_mode:
        value, valid = results[f"{name}_per_mode"]
        assert bool(valid[0].all()) and not bool(valid[1].any())
        torch.testing.assert_close(value[0], everyone[f"{name}_per_mode"].value[0])
    with pytest.raises(ValueError, match="map_valid"):
        compute_metrics(["offroad"], pred, area=area, map_valid=torch.tensor([1, 0]))
