"""The scorer's pieces: per-mode metric values and the step grid of coarser predictions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import ontrack
from ontrack.metrics import compute_metrics
from ontrack.scoring.scores import step_index


def test_per_mode_values_average_to_the_per_sample_metric() -> None:
    road = np.array([[-50.0, -5.0], [150.0, -5.0], [150.0, 5.0], [-50.0, 5.0]])
    area = ontrack.DrivableArea.from_rings([[road]], dtype=torch.float64)
    lanes = ontrack.Centerlines.from_polylines(
        [[np.stack([np.arange(-50.0, 150.0), np.zeros(200)], 1)]], dtype=torch.float64
    )
    t = torch.arange(1, 61, dtype=torch.float64) * 0.1
    modes = [torch.stack([10 * t, k * t], -1) for k in (0.0, 2.0, -3.0)]
    pred = torch.stack(modes).unsqueeze(0)  # (1, 3, 60, 2); modes 1 and 2 leave the road
    mode_valid = torch.tensor([[True, True, False]])
    r = compute_metrics(
        ["offroad", "direction"], pred, area=area, centerlines=lanes,
        start=torch.zeros(1, 2, dtype=torch.float64), mode_valid=mode_valid,
        per_mode=["offroad", "direction"],
    )  # fmt: skip
    off = r["offroad_per_mode"]
    assert off.value.shape == (1, 3) and off.valid.tolist() == [[True, True, False]]
    # hand computation: mode 1 is at y = 0.2 t metres, outside |y| > 5 after 2.5 s
    y = 2.0 * t
    expected = torch.clamp(y - 5.0 + 0.5, min=0).sum()
    assert float(off.value[0, 0]) == 0.0
    assert float(off.value[0, 1]) == pytest.approx(float(expected))
    assert float(r["offroad"].value[0]) == pytest.approx(float(off.value[0, :2].mean()))
    d = r["direction_per_mode"]
    assert float(r["direction"].value[0]) == pytest.approx(float(d.value[0, :2].mean()))


def test_step_index_of_coarser_predictions() -> None:
    assert step_index(60, 60) is None
    assert step_index(60, 12).tolist() == [4, 9, 14, 19, 24, 29, 34, 39, 44, 49, 54, 59]
    assert step_index(60, 30).tolist()[:3] == [1, 3, 5]
    with pytest.raises(ValueError, match="expected 60 points or a divisor of it, got 7"):
        step_index(60, 7)
