"""The scorer's pieces: per-mode metric values, the step grid of coarser predictions, the
metric options and the variants of a batch."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import ontrack
from ontrack.data.batch import AgentBatch
from ontrack.data.samples import AgentSample, collate_samples
from ontrack.data.sources import load_samples
from ontrack.formats.evaluation.files import NO_ATTACK
from ontrack.losses.config import PAPER_MARGINS, MapLossConfig
from ontrack.metrics import DEFAULT_MISS_THRESHOLD_M, MetricConfig, compute_metrics
from ontrack.scoring.scores import (
    SCORE_DTYPE,
    Variant,
    score_batch,
    score_variant,
    step_index,
)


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


@pytest.fixture(scope="module")
def real_samples(sample_data: Path) -> list[AgentSample]:
    """Four real nuScenes samples."""
    return load_samples(sample_data / "nuscenes-prediction-samples", limit=4).samples


@pytest.fixture(scope="module")
def real_batch(real_samples: list[AgentSample]) -> AgentBatch:
    """The real samples collated in the scoring dtype."""
    return collate_samples(real_samples, dtype=SCORE_DTYPE)


def _ground_truth_modes(batch: AgentBatch, lateral: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Two modes per sample: the ground truth, and the ground truth shifted ``lateral`` metres."""
    gt = batch.future.to(SCORE_DTYPE)
    shifted = gt + torch.tensor([0.0, lateral], dtype=SCORE_DTYPE)
    pred = torch.stack([shifted, gt + torch.tensor([0.0, 2 * lateral], dtype=SCORE_DTYPE)], 1)
    prob = torch.tensor([[0.6, 0.4]], dtype=SCORE_DTYPE).expand(batch.batch_size, 2)
    return pred, prob


def test_metric_options_reach_the_metrics(real_batch: AgentBatch) -> None:
    pred, prob = _ground_truth_modes(real_batch, 1.5)  # best mode 1.5 m from the ground truth
    default = score_batch(real_batch, pred, prob)
    assert (default["miss_rate"] == 0.0).all()  # 1.5 m is within the default 2 m
    tight = score_batch(real_batch, pred, prob, options=MetricConfig(miss_threshold=1.0))
    assert (tight["miss_rate"] == 1.0).all()
    wide = MetricConfig(margins=MapLossConfig(offroad_margin=10.0))
    offroad = score_batch(real_batch, pred, prob, options=wide)["offroad"]
    defined = np.isfinite(default["offroad"])
    assert defined.any()  # vehicles with map coverage
    # A wider margin asks every point to keep farther inside: more offroad, never less.
    assert (offroad[defined] >= default["offroad"][defined]).all()
    assert (offroad[defined] > default["offroad"][defined]).any()


def test_metric_options_write_the_settings_of_summary_json() -> None:
    margins = MapLossConfig(yaw_margin=0.5)
    written = MetricConfig(margins, miss_threshold=4.0).to_dict()
    assert written == {**dataclasses.asdict(margins), "miss_threshold": 4.0}
    assert MetricConfig().to_dict() == {
        **dataclasses.asdict(PAPER_MARGINS),
        "miss_threshold": DEFAULT_MISS_THRESHOLD_M,
    }
    for bad in (0.0, -1.0, math.inf, math.nan, True):
        with pytest.raises(ValueError, match="miss_threshold: expected a finite number > 0"):
            MetricConfig(miss_threshold=bad)


def test_attacked_batches_are_scored_as_variants(real_samples: list[AgentSample]) -> None:
    from ontrack.attack import attack_batch

    batch = collate_samples(real_samples, map_dtype=torch.float32)  # as the predict loop's
    (attacked,) = attack_batch(batch, [("smooth_turn", 3.0)])
    pred, prob = _ground_truth_modes(attacked.batch, 0.5)
    rows = score_variant(attacked, pred, prob)  # attack_batch's output as it comes
    assert rows["attack_kind"] == ["smooth_turn"] * batch.batch_size
    assert rows["attack_power"].tolist() == [3.0] * batch.batch_size
    same = score_batch(attacked.batch, pred, prob, kind="smooth_turn", power=3.0)
    np.testing.assert_array_equal(rows["offroad"], same["offroad"])
    original = score_variant(Variant(NO_ATTACK, 0.0, batch), pred, prob)
    assert original["attack_kind"] == [NO_ATTACK] * batch.batch_size
