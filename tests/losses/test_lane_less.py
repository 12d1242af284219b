"""A batch in which no scene has a centreline (or a drivable area) is legal input.

A parking lot, a scene cropped away from its lanes, a batch of one such scene: the direction
loss is 0 with zero (finite) gradients and the direction metrics are not valid, exactly as for
one lane-less scene among others; the same for an all-empty drivable area on the torch path.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import ontrack
from ontrack.losses import AuxiliaryLoss, LossWeights, direction_consistency_loss, offroad_loss
from ontrack.metrics import compute_metrics
from tests.real_maps import nuscenes_sample_area, nuscenes_sample_files


@pytest.fixture(params=["numba", "torch"])
def backend(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", request.param)
    return str(request.param)


def _backwards_on_a_lane(steps: int) -> tuple[torch.Tensor, ontrack.Centerlines]:
    """A lane along +x (1 m spacing) and one mode driving along it the wrong way, 1 m a step."""
    lane = np.stack([np.arange(-100.0, 101.0), np.zeros(201)], 1)
    lanes = ontrack.Centerlines.from_polylines([[lane]])
    path = torch.stack([-torch.arange(1.0, steps + 1), torch.zeros(steps)], -1)
    return path.view(1, 1, steps, 2), lanes


def test_direction_on_a_batch_without_any_centreline(backend: str) -> None:
    pred = (torch.randn(1, 3, 12, 2).cumsum(2)).requires_grad_(True)
    lanes = ontrack.Centerlines.from_polylines([[]])
    start = torch.zeros(1, 2)
    loss = direction_consistency_loss(pred, lanes, start)
    assert loss.shape == (1, 3) and torch.equal(loss, torch.zeros(1, 3))
    loss.sum().backward()
    assert pred.grad is not None and torch.equal(pred.grad, torch.zeros_like(pred))
    assert direction_consistency_loss(pred, lanes, start, reduction="mean").item() == 0.0
    metrics = compute_metrics(
        ["direction", "wrong_direction_rate"], pred.detach(), centerlines=lanes, start=start
    )
    for result in metrics.values():
        assert not result.valid.any()
    near = ontrack.nearest_centerline_point(pred.detach()[:, 0], lanes)
    assert not near.valid.any() and torch.equal(near.distance, torch.zeros(1, 12))


def test_lane_less_scene_next_to_a_real_one(backend: str) -> None:
    """The scene with a lane keeps its hand-computed value; the lane-less one is 0, not valid."""
    steps = 10
    wrong_way, lane = _backwards_on_a_lane(steps)
    lane_points = lane.points[0, lane.mask[0]].numpy()
    lanes = ontrack.Centerlines.from_polylines([[lane_points], []])
    pred = torch.cat([wrong_way, wrong_way], 0)
    start = torch.zeros(2, 2)
    loss = direction_consistency_loss(pred, lanes, start)
    # On the lane (no distance cost), heading pi against yaw 0: pi - pi/3 per step.
    expected = steps * (math.pi - math.pi / 3)
    torch.testing.assert_close(loss, torch.tensor([[expected], [0.0]]), rtol=1e-5, atol=1e-5)
    valid = compute_metrics(["direction"], pred, centerlines=lanes, start=start)["direction"]
    assert valid.valid.tolist() == [True, False]


def test_objective_on_a_lane_less_real_scene(sample_data: Path, backend: str) -> None:
    """A real nuScenes drivable area without centrelines: the objective trains on offroad only."""
    real = nuscenes_sample_area(nuscenes_sample_files(sample_data)[0])
    area = ontrack.DrivableArea.from_rings([real.rings], dtype=torch.float64)
    lanes = ontrack.Centerlines.from_polylines([[]], dtype=torch.float64)
    centre = torch.as_tensor(real.targets[0], dtype=torch.float64)
    torch.manual_seed(0)
    pred = (centre + torch.randn(1, 6, 60, 2, dtype=torch.float64).cumsum(2)).requires_grad_(True)
    objective = AuxiliaryLoss(LossWeights(offroad=1.0, direction=1.0))
    out = objective(pred, area=area, centerlines=lanes, start=centre.view(1, 2))
    assert out.direction.item() == 0.0
    torch.testing.assert_close(out.total, offroad_loss(pred, area, reduction="mean"))
    out.total.backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all()


def test_offroad_on_a_batch_without_any_area(backend: str) -> None:
    pred = torch.randn(2, 2, 5, 2, requires_grad=True)
    area = ontrack.DrivableArea.from_rings([[], []])
    loss = offroad_loss(pred, area)
    assert torch.equal(loss, torch.zeros(2, 2))
    loss.sum().backward()
    assert pred.grad is not None and torch.equal(pred.grad, torch.zeros_like(pred))
