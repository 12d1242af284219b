"""compute_metrics' input contract: probabilities >= 0, coordinates within COORDINATE_RANGE,
empty batches, and pairwise diversity in bounded memory whatever the number of modes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from ontrack import Centerlines, DrivableArea
from ontrack._limits import COORDINATE_RANGE
from ontrack.losses import diversity as diversity_module
from ontrack.losses import diversity_loss, pairwise_mode_distance
from ontrack.metrics import METRICS, brier_min_fde, compute_metrics


def _inputs(batch: int = 2, modes: int = 3, steps: int = 5) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(batch, modes, steps, 2, generator=g, dtype=torch.float64)
    return {
        "pred": pred,
        "gt": torch.randn(batch, steps, 2, generator=g, dtype=torch.float64),
        "prob": torch.full((batch, modes), 1.0 / modes, dtype=torch.float64),
    }


def _maps(batch: int) -> tuple[DrivableArea, Centerlines]:
    square = np.array([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]])
    line = np.array([[-10.0, 0.0], [10.0, 0.0]])
    area = DrivableArea.from_rings([[square]] * max(batch, 1)).to(dtype=torch.float64)
    lanes = Centerlines.from_polylines([[line]] * max(batch, 1)).to(dtype=torch.float64)
    return area[0:batch], lanes[0:batch]


def test_negative_probabilities_are_refused() -> None:
    x = _inputs()
    prob = x["prob"].clone()
    prob[1, 2] = -0.25
    with pytest.raises(ValueError, match=r"prob: negative probability -0\.25 at index \(1, 2\)"):
        compute_metrics(["brier_min_fde"], x["pred"], gt=x["gt"], prob=prob)
    with pytest.raises(ValueError, match="prob: negative probability"):
        brier_min_fde(x["pred"], x["gt"], prob)
    with pytest.raises(ValueError, match="prob: contains NaN"):
        compute_metrics(["min_ade"], x["pred"], gt=x["gt"], prob=prob.clamp_min(0) / 0)


@pytest.mark.parametrize(("name", "value"), [("gt", 1e12), ("pred", 1e17), ("pred", -1e155)])
def test_coordinates_beyond_the_range_are_errors(name: str, value: float) -> None:
    x = _inputs()
    x[name] = x[name].clone()
    x[name].view(-1)[7] = value
    with pytest.raises(ValueError, match=rf"{name}: value .* beyond \+-100000 m"):
        compute_metrics(["min_ade"], x["pred"], gt=x["gt"])
    x[name].view(-1)[7] = 0.99 * COORDINATE_RANGE  # within the range: scored
    assert compute_metrics(["min_ade"], x["pred"], gt=x["gt"])["min_ade"].valid.all()


def test_an_empty_batch_gives_empty_results_for_every_metric() -> None:
    x = _inputs(batch=0)
    area, lanes = _maps(0)
    results = compute_metrics(
        list(METRICS), x["pred"], gt=x["gt"], prob=x["prob"], area=area, centerlines=lanes,
        start=torch.zeros(0, 2, dtype=torch.float64), per_mode=["offroad", "direction"],
    )  # fmt: skip
    assert set(results) == {*METRICS, "offroad_per_mode", "direction_per_mode"}
    for name in METRICS:
        assert results[name].value.shape == (0,) and results[name].valid.shape == (0,), name
        assert results[name].valid.dtype == torch.bool
    assert results["offroad_per_mode"].value.shape == (0, 3)


def test_pairwise_distances_in_blocks_equal_all_pairs(monkeypatch: pytest.MonkeyPatch) -> None:
    g = torch.Generator().manual_seed(1)
    pred = torch.randn(3, 7, 11, 2, generator=g, dtype=torch.float64, requires_grad=True)
    valid = torch.rand(3, 7, 11, generator=g) > 0.2
    whole, whole_valid = pairwise_mode_distance(pred, valid)
    (grad_whole,) = torch.autograd.grad(diversity_loss(pred, valid=valid).sum(), pred)
    # all-pairs, written out here: mean over shared valid steps of |y_i - y_j|
    diff = (pred[:, :, None] - pred[:, None]).norm(dim=-1)
    both = valid[:, :, None] & valid[:, None]
    expected = (diff * both).sum(-1) / both.sum(-1).clamp_min(1)
    torch.testing.assert_close(whole, expected, rtol=1e-12, atol=1e-12)
    monkeypatch.setattr(diversity_module, "PAIR_CHUNK_ELEMENTS", 3 * 2 * 7 * 11)  # 2 modes
    blocks, blocks_valid = pairwise_mode_distance(pred, valid)
    (grad_blocks,) = torch.autograd.grad(diversity_loss(pred, valid=valid).sum(), pred)
    assert torch.equal(blocks, whole) and torch.equal(blocks_valid, whole_valid)
    # gradients are accumulated block by block: the same up to the order of the sums
    torch.testing.assert_close(grad_blocks, grad_whole, rtol=1e-12, atol=1e-14)


_PEAK = """
import resource, torch
from ontrack.metrics import compute_metrics
pred = torch.randn(4, 500, 60, 2, dtype=torch.float64)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
value = compute_metrics(["diversity"], pred)["diversity"].value
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(before, after, float(value.sum()))
"""


def test_diversity_of_500_modes_stays_in_bounded_memory() -> None:
    """4 x 500 modes x 60 steps: all pairs at once are 4 x 500^2 x 60 x 2 float64 (0.96 GB
    per intermediate, ~3 GB in all); in blocks the peak grows by 0.23 GB (bound 0.5 GB)."""
    result = subprocess.run(
        [sys.executable, "-c", _PEAK], capture_output=True, text=True, check=True, timeout=300
    )
    before, after, value = result.stdout.split()
    growth_gb = (int(after) - int(before)) / 2**20
    print(f"peak RSS growth of diversity over 4 x 500 modes: {growth_gb:.2f} GB")
    assert float(value) > 0
    assert growth_gb < 0.5
