"""One MapLossConfig: the margins of the objective, the losses, the metrics and training."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import ontrack
from ontrack.losses import (
    PAPER_MARGINS,
    AuxiliaryLoss,
    LossWeights,
    MapLossConfig,
    offroad_loss,
    offroad_terms,
)
from tests.real_maps import nuscenes_sample_area, nuscenes_sample_files


def test_paper_values_and_validation() -> None:
    assert dataclasses.astuple(PAPER_MARGINS) == (0.5, 2.0, math.pi / 3, 0.05, 2.0)
    with pytest.raises(ValueError, match="offroad_margin: expected a finite number >= 0"):
        MapLossConfig(offroad_margin=-1.0)
    with pytest.raises(ValueError, match="yaw_margin: expected a number in \\[0, pi\\]"):
        MapLossConfig(yaw_margin=4.0)
    with pytest.raises(ValueError, match="feasibility_threshold: expected a number > 0"):
        MapLossConfig(feasibility_threshold=0.0)


def test_margin_by_hand() -> None:
    """A point 0.3 m inside a straight road edge pays margin - 0.3 per step."""
    road = [[-50.0, -5.0], [50.0, -5.0], [50.0, 5.0], [-50.0, 5.0]]
    area = ontrack.DrivableArea.from_rings([[road]], dtype=torch.float64)
    pred = torch.tensor([[[[0.0, 4.7]] * 3]], dtype=torch.float64)  # (1, 1, 3, 2)
    for margin in (PAPER_MARGINS.offroad_margin, 1.0):
        objective = AuxiliaryLoss(
            LossWeights(offroad=1.0), margins=MapLossConfig(offroad_margin=margin)
        )
        value = objective(pred, area=area).offroad
        torch.testing.assert_close(value, torch.tensor(3 * (margin - 0.3), dtype=torch.float64))


def test_objective_uses_the_reported_offroad_path(sample_data: Path) -> None:
    """The training objective's offroad term is offroad_loss's own number (fused kernel on CPU),
    equal to the per-point terms summed over time."""
    files = nuscenes_sample_files(sample_data)[:4]
    reals = [nuscenes_sample_area(f) for f in files]
    area = ontrack.DrivableArea.from_rings([r.rings for r in reals])
    centre = torch.as_tensor(np.stack([r.targets[0] for r in reals]), dtype=torch.float32)
    torch.manual_seed(0)
    pred = centre.view(4, 1, 1, 2) + torch.randn(4, 6, 60, 2).cumsum(2) * 0.7
    pred.requires_grad_(True)
    out = AuxiliaryLoss(LossWeights(offroad=1.0))(pred, area=area)
    assert out.offroad > 0
    assert torch.equal(out.offroad, offroad_loss(pred, area, reduction="mean"))
    terms = offroad_terms(pred, area)
    per_point = (terms.penalty.sum(-1).sum() / terms.valid.any(-1).sum()).detach()
    torch.testing.assert_close(out.offroad.detach(), per_point, rtol=1e-5, atol=1e-5)


def test_training_settings_carry_one_config(tmp_path: Path) -> None:
    from ontrack.training.run import build_module, prepare_run

    settings, _ = prepare_run(
        [
            "model=autobots_tiny",
            "aux=offroad",
            "aux.margins.offroad=1.0",
            "aux.margins.yaw=0.5",
            f"run_dir={tmp_path / 'run'}",
        ]
    )
    expected = MapLossConfig(offroad_margin=1.0, yaw_margin=0.5)
    assert settings.aux.margins == expected
    module = build_module(settings)
    assert module.aux_loss.margins is settings.aux.margins
    for metrics in (module.train_metrics, module.val_metrics):
        assert {k: metrics.options[k] for k in expected.metric_options()} == dataclasses.asdict(
            expected
        )
