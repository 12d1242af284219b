"""The opt-in torch.compile kernels of the torch backend give the eager results."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ontrack import Centerlines, DrivableArea
from ontrack.geometry import use_compiled_kernels
from ontrack.losses import direction_consistency_loss, offroad_loss


def test_compiled_kernels_match_eager(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", "torch")
    rng = np.random.default_rng(0)
    square = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]]
    area = DrivableArea.from_rings([[square]] * 3)
    xs = np.arange(0.0, 40.0)
    lanes = Centerlines.from_polylines([[np.stack([xs, np.full_like(xs, 20.0)], 1)]] * 3)
    pred = torch.as_tensor(rng.normal(0, 1, (3, 4, 30, 2)).cumsum(2) + 20, dtype=torch.float32)

    def losses() -> tuple[torch.Tensor, torch.Tensor]:
        return offroad_loss(pred, area), direction_consistency_loss(pred, lanes)

    eager = losses()
    use_compiled_kernels(True)
    try:
        compiled = losses()
        other_size = offroad_loss(pred[:2], area[0:2])
    finally:
        use_compiled_kernels(False)
    for a, b in zip(eager, compiled, strict=True):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(other_size, eager[0][:2])
