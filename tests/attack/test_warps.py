"""The warps: exactness, closed forms at the joins, derivatives, speed limit, variant parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ontrack.attack import (
    KINDS,
    POWERS,
    TABLE_II_VARIANTS,
    AttackVariant,
    lateral_offset,
    min_turn_radius,
    parse_variants,
    speed_limit,
    unwarp_points,
    warp_directions,
    warp_points,
)

B = 5.0
K = 2 * math.pi / 60


def _points(n: int = 20000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-120, 120, size=(n, 2))
    p[:50, 1] = -0.0  # signed zeros must survive where nothing moves
    p[50:60, 0] = B  # exactly on the border
    return p


@pytest.mark.parametrize(("kind", "power"), TABLE_II_VARIANTS)
def test_behind_border_bit_for_bit_and_exact_inverse(kind: str, power: float) -> None:
    p = _points()
    behind = p[:, 0] < B
    for array in (p, p.astype(np.float32), torch.from_numpy(p), torch.from_numpy(p).float()):
        w = warp_points(array, kind, power)
        assert type(w) is type(array) and w.dtype == array.dtype and w.shape == array.shape
        wn = np.asarray(w)
        an = np.asarray(array)
        assert np.array_equal(wn[behind].view(np.uint8), an[behind].view(np.uint8))
        assert np.array_equal(wn[:, 0], an[:, 0])  # x never moves
    w = warp_points(p, kind, power)
    assert np.abs(unwarp_points(w, kind, power) - p).max() <= 1e-9
    assert np.abs(warp_points(unwarp_points(p, kind, power), kind, power) - p).max() <= 1e-9
    # ahead of the border the offset is the closed form, computed here independently
    u = p[:, 0] - B
    g = np.where(u < 10, power * u**3 / 3000, power * u / 10 - 2 * power / 3)
    g2 = np.where(u - 10 < 10, power * (u - 10) ** 3 / 3000, power * (u - 10) / 10 - 2 * power / 3)
    expected = {
        "smooth_turn": np.where(u >= 0, g, 0.0),
        "double_turn": np.where(u >= 0, g, 0.0) - np.where(u >= 10, g2, 0.0),
        "ripple_road": np.where(u >= 0, power * (1 - np.cos(K * u)), 0.0),
    }[kind]
    assert np.abs(w[:, 1] - p[:, 1] - expected).max() <= 1e-9


@pytest.mark.parametrize("power", POWERS)
def test_values_and_slopes_at_the_joins(power: float) -> None:
    eps = 1e-9
    x = np.array([B + 10 - eps, B + 10, B + 10 + eps])
    f = lateral_offset(x, "smooth_turn", power)
    d1 = lateral_offset(x, "smooth_turn", power, derivative=1)
    assert np.allclose(f, power / 3, atol=1e-8) and np.allclose(d1, power / 10, atol=1e-8)
    # the linear continuation keeps the slope P / 10 (not the public code's derivative)
    far = np.array([B + 20.0, B + 55.0])
    assert np.allclose(
        lateral_offset(far, "smooth_turn", power), power * (far - B) / 10 - 2 * power / 3
    )
    assert np.allclose(lateral_offset(far, "smooth_turn", power, derivative=1), power / 10)
    assert np.allclose(lateral_offset(far, "smooth_turn", power, derivative=2), 0.0)
    # double turn: first join at u = 10, second at u = 20 (x = 25): shift of exactly P after it
    x2 = np.array([B + 20 - eps, B + 20, B + 20 + eps, B + 60])
    assert np.allclose(lateral_offset(x2, "double_turn", power), power, atol=1e-8)
    assert np.allclose(lateral_offset(x2, "double_turn", power, derivative=1), 0.0, atol=1e-8)
    assert np.allclose(lateral_offset(x, "double_turn", power), power / 3, atol=1e-8)
    assert np.allclose(lateral_offset(x, "double_turn", power, derivative=1), power / 10, atol=1e-8)
    # ripple: zero value and slope at the border, peak 2P at x = 35
    assert lateral_offset(np.array([B + 30.0]), "ripple_road", power)[0] == pytest.approx(2 * power)
    start = np.array([B - eps, B])
    for kind in KINDS:
        assert np.allclose(lateral_offset(start, kind, power), 0.0, atol=1e-12)
        assert np.allclose(lateral_offset(start, kind, power, derivative=1), 0.0, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_match_finite_differences(kind: str) -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-10, 80, size=4000)
    joins = np.array([B, B + 10, B + 20])
    x = x[np.abs(x[:, None] - joins).min(1) > 1e-3]
    h = 1e-5
    for power in POWERS:
        for order in (1, 2):
            lower = order - 1
            fd = (
                lateral_offset(x + h, kind, power, derivative=lower)
                - lateral_offset(x - h, kind, power, derivative=lower)
            ) / (2 * h)
            exact = lateral_offset(x, kind, power, derivative=order)
            assert np.abs(fd - exact).max() < 1e-6, (kind, power, order)
    t = torch.linspace(-5, 80, 1001, dtype=torch.float64)
    t = t[(t[:, None] - torch.tensor(joins)).abs().min(1).values > 1e-3].requires_grad_(True)
    (grad,) = torch.autograd.grad(lateral_offset(t, kind, 2.0).sum(), t)
    assert torch.allclose(grad, lateral_offset(t.detach(), kind, 2.0, derivative=1))


def test_warp_directions_is_the_jacobian() -> None:
    rng = np.random.default_rng(2)
    p = rng.uniform(-20, 80, size=(500, 2))
    v = rng.normal(size=(500, 2))
    h = 1e-6
    for kind, power in TABLE_II_VARIANTS:
        fd = (warp_points(p + h * v, kind, power) - warp_points(p - h * v, kind, power)) / (2 * h)
        mask = np.abs(p[:, 0, None] - np.array([B, B + 10, B + 20])).min(1) > 1e-3
        assert np.abs(warp_directions(p, v, kind, power) - fd)[mask].max() < 1e-6


def test_turn_radius_and_speed_limit_closed_forms() -> None:
    for power in POWERS:
        a = abs(power)
        # smooth turn: the largest curvature is at the end of the cubic (u = 10-)
        kappa = (a / 50) / (1 + (a / 10) ** 2) ** 1.5
        assert min_turn_radius("smooth_turn", power) == pytest.approx(1 / kappa, rel=1e-6)
        # double turn: curvature P/50 where the slope is back to zero (u = 20-)
        assert min_turn_radius("double_turn", power) == pytest.approx(50 / a, rel=1e-6)
        # ripple: P k^2 where the slope is zero
        assert min_turn_radius("ripple_road", power) == pytest.approx(1 / (a * K * K), rel=1e-6)
        for kind in KINDS:
            r = min_turn_radius(kind, power)
            assert speed_limit(kind, power) == pytest.approx(math.sqrt(0.7 * 9.8 * r))
    assert math.isinf(speed_limit("ripple_road", 0.0))
    print(
        "speed limits m/s (P=1, 3): "
        + ", ".join(f"{k} {speed_limit(k, 1):.1f} / {speed_limit(k, 3):.1f}" for k in KINDS)
    )


def test_variants_and_parsing() -> None:
    assert len(TABLE_II_VARIANTS) == 18 == len(set(TABLE_II_VARIANTS))
    assert {v.kind for v in TABLE_II_VARIANTS} == set(KINDS)
    assert parse_variants("all") == TABLE_II_VARIANTS
    assert parse_variants("smooth_turn:2, ripple_road:-1") == (
        AttackVariant("smooth_turn", 2.0),
        AttackVariant("ripple_road", -1.0),
    )
    assert parse_variants("double_turn") == tuple(AttackVariant("double_turn", p) for p in POWERS)
    assert parse_variants(None) == parse_variants("none") == parse_variants("") == ()
    assert parse_variants(["smooth_turn:1.5", "smooth_turn:1.5"]) == (
        AttackVariant("smooth_turn", 1.5),
    )
    assert str(AttackVariant("ripple_road", -1.0)) == "ripple_road:-1"
    kind, power = TABLE_II_VARIANTS[0]
    assert (kind, power) == ("smooth_turn", -3.0)
    with pytest.raises(ValueError, match="'sharp_turn:2'"):
        parse_variants("sharp_turn:2")
    with pytest.raises(ValueError, match="finite power"):
        parse_variants("smooth_turn:big")
    with pytest.raises(ValueError, match="finite power"):
        parse_variants("smooth_turn:inf")


def test_bad_input_is_named() -> None:
    p = np.zeros((3, 2))
    with pytest.raises(ValueError, match="kind"):
        warp_points(p, "zigzag", 1.0)
    with pytest.raises(ValueError, match="power"):
        warp_points(p, "smooth_turn", math.nan)
    with pytest.raises(ValueError, match=r"points: expected shape \(\.\.\., 2\)"):
        warp_points(np.zeros((3, 3)), "smooth_turn", 1.0)
    with pytest.raises(ValueError, match="floating"):
        warp_points(np.zeros((3, 2), dtype=np.int64), "smooth_turn", 1.0)
    with pytest.raises(ValueError, match="derivative"):
        lateral_offset(p[:, 0], "smooth_turn", 1.0, derivative=3)
    with pytest.raises(ValueError, match="vectors"):
        warp_directions(p, np.zeros((2, 2)), "smooth_turn", 1.0)
