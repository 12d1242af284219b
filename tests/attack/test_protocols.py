"""Attack protocols on real samples: the paper's released code moves positions and nothing else."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ontrack.attack import AttackProtocol, attack_batch, attack_sample
from ontrack.data.samples import collate_samples
from tests.attack.conftest import RealSample

BORDER = 5.0


def _offset(x: np.ndarray, kind: str, power: float) -> np.ndarray:
    """The warps as README states them (written out here, not taken from the library)."""
    u = np.maximum(x - BORDER, 0.0)
    if kind == "smooth_turn":
        return np.where(u <= 10, power * u**3 / 3000, power * 1000 / 3000 + power / 10 * (u - 10))
    assert kind == "ripple_road"
    return power * (1 - np.cos(2 * np.pi * u / 60))


@pytest.mark.parametrize(("kind", "power"), [("smooth_turn", 3.0), ("ripple_road", -2.0)])
def test_paper_protocol_moves_positions_only(
    real_samples: list[RealSample], kind: str, power: float
) -> None:
    batch = collate_samples([r.sample for r in real_samples], dtype=torch.float64)
    ((_, _, bent),) = attack_batch(batch, [(kind, power)], protocol="paper")
    # Kept bit for bit: headings, velocities, polyline directions, the future, centrelines.
    for name in ("agent_heading", "agent_velocity", "polyline_direction", "future"):
        assert torch.equal(getattr(bent, name), getattr(batch, name)), name
    for name in ("points", "yaw", "mask"):
        assert torch.equal(getattr(bent.centerlines, name), getattr(batch.centerlines, name))
    # Positions move by exactly (0, f(x)), where they are valid; x never changes.
    for name, valid in (
        ("agent_position", batch.agent_valid),
        ("polyline_position", batch.polyline_valid),
    ):
        before, after = getattr(batch, name).numpy(), getattr(bent, name).numpy()
        keep = valid.numpy()
        np.testing.assert_array_equal(after[..., 0], before[..., 0])
        moved = after[..., 1] - before[..., 1]
        np.testing.assert_allclose(
            moved[keep], _offset(before[..., 0], kind, power)[keep], rtol=0, atol=1e-12
        )
        np.testing.assert_array_equal(after[~keep], before[~keep])
    # The area's vertices move by f(x), and none is added (no densifying).
    for i in range(batch.batch_size):
        old, new = batch.area.edge_arrays(i), bent.area.edge_arrays(i)
        assert new.shape == old.shape
        for end in (0, 1):
            np.testing.assert_array_equal(new[:, end, 0], old[:, end, 0])
            np.testing.assert_allclose(
                new[:, end, 1] - old[:, end, 1], _offset(old[:, end, 0], kind, power), atol=1e-12
            )
    assert all(e["attack_kind"] == kind for e in bent.extras)


def test_faithful_protocol_is_the_default_and_differs(real_samples: list[RealSample]) -> None:
    sample = real_samples[0].sample
    default = attack_sample(sample, "smooth_turn", 3.0)
    faithful = attack_sample(sample, "smooth_turn", 3.0, protocol=AttackProtocol.FAITHFUL)
    paper = attack_sample(sample, "smooth_turn", 3.0, protocol="paper")
    np.testing.assert_array_equal(default.future, faithful.future)
    assert len(faithful.area_edges) > len(paper.area_edges) == len(sample.area_edges)
    np.testing.assert_array_equal(paper.future, sample.future)
    assert not np.array_equal(faithful.future, sample.future)


def test_bad_protocols_are_refused(real_samples: list[RealSample]) -> None:
    sample = real_samples[0].sample
    with pytest.raises(ValueError, match="protocol: expected one of faithful, paper"):
        attack_sample(sample, "smooth_turn", 1.0, protocol="s-attak")
    with pytest.raises(ValueError, match="paper protocol never corrects the speed"):
        attack_sample(sample, "smooth_turn", 1.0, protocol="paper", speed_correction=True)
