"""The s-attack protocol (the original Scene Attack benchmark): its variants, its speed
correction, and SOR / HOR of the most probable mode on a bent road counted by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ontrack.attack import (
    S_ATTACK_VARIANTS,
    TABLE_II_VARIANTS,
    AttackProtocol,
    attack_sample,
    parse_variants,
    speed_limit,
    warp_points,
)
from ontrack.maps import DrivableArea
from ontrack.metrics import compute_metrics
from tests.attack.conftest import RealSample

SOR, HOR = "top_mode_offroad_point_rate", "top_mode_offroad_rate"


def test_all_means_54_variants_with_s_attack_and_18_otherwise() -> None:
    got = parse_variants("all", AttackProtocol.S_ATTACK)
    assert got == S_ATTACK_VARIANTS and len(got) == 3 * 18
    powers = [p for k, p in got if k == "ripple_road"]
    assert powers == [-9, -8, -7, -6, -5, -4, -3, -2, -1, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    assert parse_variants("all") == parse_variants("all", "paper") == TABLE_II_VARIANTS
    assert len(TABLE_II_VARIANTS) == 18
    assert len(parse_variants("double_turn", "s-attack")) == 18  # a bare kind: every power
    assert parse_variants("smooth_turn:12", "s-attack") == (("smooth_turn", 12.0),)
    with pytest.raises(ValueError, match="protocol: expected one of faithful, paper, s-attack"):
        parse_variants("all", "s-attak")


def test_s_attack_is_the_faithful_warp_with_the_speed_correction_always_on(
    real_samples: list[RealSample],
) -> None:
    slowed = 0
    for r in real_samples:
        s = r.sample
        got = attack_sample(s, "double_turn", 9.0, protocol="s-attack")
        same = attack_sample(s, "double_turn", 9.0, protocol="faithful", speed_correction=True)
        for name in ("agent_position", "agent_velocity", "agent_heading", "future", "area_edges"):
            np.testing.assert_array_equal(getattr(got, name), getattr(same, name), err_msg=name)
        # The bent road's limit sqrt(0.7 * 9.8 * R_min): the double turn's sharpest point is
        # the end of its second turn (x -> 25 m), where f'' -> -P / 50 and f' -> 0, so
        # R_min = 50 / P (the end of the first turn, f'' = P / 50 with f' = P / 10, is wider).
        limit = math.sqrt(0.7 * 9.8 * 50 / 9)
        assert speed_limit("double_turn", 9.0) == pytest.approx(limit, rel=1e-6)
        target = got.agent_velocity[0][s.agent_valid[0]]
        assert np.linalg.norm(target, axis=-1).max() <= limit * (1 + 1e-5)
        slowed += got.extras["attack_speed_scale"] < 1.0
    assert slowed > 0  # some nuScenes target drove faster than 6.2 m/s
    sample = real_samples[0].sample
    with pytest.raises(ValueError, match="s-attack protocol always corrects the speed"):
        attack_sample(sample, "smooth_turn", 1.0, protocol="s-attack", speed_correction=False)


def _strip(power: float | None) -> DrivableArea:
    """The road y in [-2, 2] for x in [-10, 100], its long edges cut every 0.25 m, bent by the
    double turn of ``power`` (None: straight)."""
    xs = np.arange(-10.0, 100.0 + 1e-9, 0.25)
    ring = np.concatenate([np.stack([xs, np.full_like(xs, -2.0)], 1),
                           np.stack([xs[::-1], np.full_like(xs, 2.0)], 1)])  # fmt: skip
    if power is not None:
        ring = warp_points(ring, "double_turn", power)
    return DrivableArea.from_rings([[ring]], dtype=torch.float64)


def test_sor_and_hor_of_the_most_probable_mode_counted_by_hand() -> None:
    x = np.arange(1.0, 61.0)  # 60 points, x = 1 .. 60 m
    straight = np.stack([x, np.zeros_like(x)], 1)  # mode 0: y = 0
    high = np.stack([x, np.full_like(x, 3.5)], 1)  # mode 1: y = 3.5
    pred = torch.as_tensor(np.stack([straight, high])[None], dtype=torch.float64)
    # Double turn, P = 3, border 5, u = x - 5: on the second turn (u = 10 + w, 0 <= w < 10)
    # f = 1 + 0.3 w - w^3 / 1000, so f(18) = 1.873, f(19) = 2.136 and f = 3 from x = 25 on.
    # Mode 0 (y = 0) leaves the road where f > 2: x = 19 .. 60, 42 of its 60 points.
    # Mode 1 (y = 3.5) is on it where f >= 1.5: f(16) = 1.299, f(17) = 1.592, so x = 1 .. 16 are
    # off, 16 of 60 points.
    bent = _strip(3.0)
    cases = [
        (bent, [0.6, 0.4], None, 42 / 60, 1.0),
        (bent, [0.4, 0.6], None, 16 / 60, 1.0),
        (bent, [0.6, 0.4], [False, True], 16 / 60, 1.0),  # the top mode does not exist
        (bent, [0.5, 0.5], None, 42 / 60, 1.0),  # equal probabilities: the first mode
        (_strip(None), [0.6, 0.4], None, 0.0, 0.0),  # the straight road: mode 0 is on it
        (_strip(None), [0.4, 0.6], None, 1.0, 1.0),  # y = 3.5 is off it everywhere
    ]
    for area, prob, modes, sor, hor in cases:
        got = compute_metrics(
            [SOR, HOR],
            pred,
            prob=torch.tensor([prob], dtype=torch.float64),
            area=area,
            mode_valid=None if modes is None else torch.tensor([modes]),
        )
        assert got[SOR].value.item() == pytest.approx(sor, abs=1e-12), (prob, modes)
        assert got[HOR].value.item() == hor, (prob, modes)
        assert bool(got[SOR].valid.item()) and bool(got[HOR].valid.item())
    # No map for the sample: not defined. No probabilities: a clear error.
    off = compute_metrics([SOR, HOR], pred, prob=torch.tensor([[0.5, 0.5]]).double(), area=bent,
                          map_valid=torch.tensor([False]))  # fmt: skip
    assert not bool(off[SOR].valid.item()) and not bool(off[HOR].valid.item())
    with pytest.raises(ValueError, match="prob: required"):
        compute_metrics([SOR], pred, area=bent)
