"""The three losses: hand-computed values, gradients, masks, module forms and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ontrack import Centerlines, DrivableArea
from ontrack.losses import (
    AuxiliaryLoss,
    DirectionConsistencyLoss,
    DiversityLoss,
    LossWeights,
    OffroadLoss,
    direction_consistency_loss,
    diversity_loss,
    feasibility_gate,
    feasible_modes,
    offroad_loss,
    offroad_terms,
    paper_weights,
)

SQUARE = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]


def square_area(batch: int = 1, dtype: torch.dtype = torch.float64) -> DrivableArea:
    return DrivableArea.from_rings([[SQUARE]] * batch, dtype=dtype)


def x_axis_lane(batch: int = 1, dtype: torch.dtype = torch.float64) -> Centerlines:
    xs = np.arange(0.0, 101.0)
    lane = np.stack([xs, np.zeros_like(xs)], 1)
    return Centerlines.from_polylines([[lane]] * batch, dtype=dtype)


# --- offroad -----------------------------------------------------------------------------------


def test_offroad_hand_computed() -> None:
    # phi: +2 (right of the square), -5 (centre), -0.2 (near the edge), +5 (corner (0,0) at 3-4-5)
    pred = torch.tensor(
        [[[[12.0, 5.0], [5.0, 5.0], [9.8, 5.0], [-3.0, -4.0]]]], dtype=torch.float64
    )
    value = offroad_loss(pred, square_area(), margin=0.5)
    assert value.shape == (1, 1)
    assert value.item() == pytest.approx(2.5 + 0.0 + 0.3 + 5.5)


def test_offroad_gradient_is_outward_normal() -> None:
    pred = torch.tensor([[[[12.0, 5.0], [-3.0, -4.0], [9.8, 5.0]]]], dtype=torch.float64)
    pred.requires_grad_(True)
    offroad_loss(pred, square_area()).sum().backward()
    expected = torch.tensor([[1.0, 0.0], [-0.6, -0.8], [1.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(pred.grad[0, 0], expected)


def test_offroad_reductions_and_masks() -> None:
    pred = torch.tensor(
        [[[[12.0, 5.0], [5.0, 5.0]], [[5.0, 5.0], [5.0, 14.0]]]], dtype=torch.float64
    )  # (1, 2, 2, 2): mode 0 -> 2.5, mode 1 -> 4.5
    area = square_area()
    assert offroad_loss(pred, area).tolist() == [[2.5, 4.5]]
    assert offroad_loss(pred, area, reduction="sum").item() == pytest.approx(7.0)
    assert offroad_loss(pred, area, reduction="mean").item() == pytest.approx(3.5)
    valid = torch.tensor([[[True], [False]]])  # mask out mode 1
    assert offroad_loss(pred, area, valid=valid, reduction="mean").item() == pytest.approx(2.5)
    step_mask = torch.tensor([[[False, True]]])  # mask out step 0 of every mode
    assert offroad_loss(pred, area, valid=step_mask).tolist() == [[0.0, 4.5]]


def test_scene_without_area_gives_zero_and_invalid() -> None:
    area = DrivableArea.from_rings([[SQUARE], []], dtype=torch.float64)
    pred = torch.full((2, 1, 3, 2), 20.0, dtype=torch.float64)
    pred[..., 1] = 5.0  # 10 m right of the square
    terms = offroad_terms(pred, area)
    assert terms.scene_valid.tolist() == [True, False]
    assert not bool(terms.valid[1].any())
    assert offroad_loss(pred, area)[1].item() == 0.0
    # the empty scene is left out of the mean: only scene 0 (3 points at phi = 10) counts
    assert offroad_loss(pred, area, reduction="mean").item() == pytest.approx(3 * 10.5)


def test_all_modes_masked_gives_zero_not_nan() -> None:
    pred = torch.full((1, 2, 3, 2), 20.0, dtype=torch.float64, requires_grad=True)
    valid = torch.zeros(1, 2, 3, dtype=torch.bool)
    loss = offroad_loss(pred, square_area(), valid=valid, reduction="mean")
    loss.backward()
    assert loss.item() == 0.0
    assert torch.isfinite(pred.grad).all()


def test_offroad_gradcheck() -> None:
    rng = np.random.default_rng(0)
    pred = torch.tensor(rng.uniform(-4, 14, (2, 3, 5, 2)), requires_grad=True)
    area = square_area(2)
    assert torch.autograd.gradcheck(lambda p: offroad_loss(p, area, margin=0.5), (pred,))


def test_offroad_module_equals_functional() -> None:
    pred = torch.randn(2, 3, 4, 2, dtype=torch.float64) * 8 + 5
    area = square_area(2)
    torch.testing.assert_close(
        OffroadLoss(0.3)(pred, area), offroad_loss(pred, area, 0.3, reduction="mean")
    )


# --- direction ---------------------------------------------------------------------------------


def _line(y: float, xs: np.ndarray, batch: int = 1) -> torch.Tensor:
    pts = np.stack([xs, np.full_like(xs, y)], 1)
    return torch.tensor(pts, dtype=torch.float64).expand(batch, 1, -1, -1).clone()


def test_direction_follows_lane_is_free() -> None:
    xs = np.arange(11.0, 41.0)
    pred = _line(1.0, xs)
    start = torch.tensor([[10.0, 1.0]], dtype=torch.float64)
    assert direction_consistency_loss(pred, x_axis_lane(), start).item() == pytest.approx(0.0)


def test_direction_against_traffic_pays_yaw_excess() -> None:
    xs = np.arange(40.0, 10.0, -1.0)  # driving towards -x on a +x lane: heading error pi
    pred = _line(0.0, xs)
    start = torch.tensor([[41.0, 0.0]], dtype=torch.float64)
    expected = len(xs) * (math.pi - math.pi / 3)
    assert direction_consistency_loss(pred, x_axis_lane(), start).item() == pytest.approx(expected)


def test_direction_lateral_offset_pays_distance_excess() -> None:
    xs = np.arange(11.0, 21.0)
    pred = _line(5.0, xs)
    start = torch.tensor([[10.0, 5.0]], dtype=torch.float64)
    assert direction_consistency_loss(pred, x_axis_lane(), start).item() == pytest.approx(10 * 3.0)


def test_direction_picks_the_lane_it_follows_at_a_crossing() -> None:
    xs = np.arange(-20.0, 21.0)
    along_x = np.stack([xs, np.zeros_like(xs)], 1)
    along_y = np.stack([np.zeros_like(xs), xs], 1)
    lanes = Centerlines.from_polylines([[along_x, along_y]], dtype=torch.float64)
    ys = np.arange(-5.0, 6.0)
    pred = torch.tensor(np.stack([np.full_like(ys, 0.5), ys], 1)).view(1, 1, -1, 2)
    start = torch.tensor([[0.5, -6.0]], dtype=torch.float64)
    assert direction_consistency_loss(pred, lanes, start).item() == pytest.approx(0.0)


def test_stopped_vehicle_has_no_yaw_penalty_and_finite_gradient() -> None:
    pred = torch.full((1, 1, 6, 2), 30.0, dtype=torch.float64)
    pred[..., 1] = 0.0
    pred.requires_grad_(True)
    start = torch.tensor([[30.0, 0.0]], dtype=torch.float64)
    loss = direction_consistency_loss(pred, x_axis_lane(), start)
    loss.sum().backward()
    assert loss.item() == 0.0
    assert torch.isfinite(pred.grad).all()


def test_first_heading_without_start_uses_second_step() -> None:
    xs = np.array([40.0, 39.0, 38.0])  # against traffic; first point has no incoming step
    pred = _line(0.0, xs)
    expected = 3 * (math.pi - math.pi / 3)
    assert direction_consistency_loss(pred, x_axis_lane()).item() == pytest.approx(expected)


def test_direction_gradcheck() -> None:
    rng = np.random.default_rng(1)
    steps = rng.normal([1.0, 0.3], 0.4, (2, 2, 6, 2))
    pred = torch.tensor(np.cumsum(steps, 2) + np.array([10.0, 2.5]), requires_grad=True)
    start = torch.tensor([[10.0, 2.5], [10.0, 2.5]], dtype=torch.float64)
    lanes = x_axis_lane(2)
    assert torch.autograd.gradcheck(
        lambda p: direction_consistency_loss(p, lanes, start, yaw_margin=0.2), (pred,)
    )


def test_direction_module_equals_functional() -> None:
    pred = torch.cumsum(torch.randn(2, 3, 5, 2, dtype=torch.float64), 2) + 20
    lanes = x_axis_lane(2)
    module = DirectionConsistencyLoss(distance_margin=1.0, yaw_margin=0.5)
    functional = direction_consistency_loss(pred, lanes, None, 1.0, 0.5, reduction="mean")
    torch.testing.assert_close(module(pred, lanes), functional)


# --- diversity ---------------------------------------------------------------------------------


def _parallel_modes(offsets: list[float], steps: int = 5) -> torch.Tensor:
    xs = torch.arange(steps, dtype=torch.float64)
    modes = [torch.stack([xs, torch.full_like(xs, o)], -1) for o in offsets]
    return torch.stack(modes).unsqueeze(0)


def test_diversity_sums_pairwise_mean_distances() -> None:
    pred = _parallel_modes([0.0, 3.0, 7.0])
    assert diversity_loss(pred).item() == pytest.approx(3.0 + 7.0 + 4.0)
    feasible = torch.tensor([[True, True, False]])
    assert diversity_loss(pred, feasible).item() == pytest.approx(3.0)
    assert diversity_loss(pred, max_distance=5.0).item() == pytest.approx(3.0 + 5.0 + 4.0)


def test_diversity_of_identical_modes_has_finite_gradient() -> None:
    pred = _parallel_modes([1.0, 1.0]).requires_grad_(True)
    diversity_loss(pred).sum().backward()
    assert torch.isfinite(pred.grad).all()


def test_diversity_gradcheck_and_module() -> None:
    pred = torch.randn(2, 3, 4, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: diversity_loss(p), (pred,))
    torch.testing.assert_close(DiversityLoss()(pred), diversity_loss(pred, reduction="mean"))


def test_feasible_modes_threshold() -> None:
    assert feasible_modes(torch.tensor([[0.0, 1.99, 2.0, 5.0]])).tolist() == [
        [True, True, False, False]
    ]


def test_feasibility_gate_is_the_indicator_with_a_ramp_gradient() -> None:
    score = torch.tensor([[0.0, 0.5, 1.99, 2.5, 5.0]], dtype=torch.float64, requires_grad=True)
    gate = feasibility_gate(score, threshold=2.0)
    assert gate.tolist() == [[1.0, 1.0, 1.0, 0.0, 0.0]]  # exactly the paper's indicator
    gate.sum().backward()
    # d/ds clamp(1 - s / 2, 0, 1): -1/2 inside the band 0 < s < 2, 0 beyond it
    assert score.grad is not None
    assert score.grad[0, 1:3].tolist() == [-0.5, -0.5]
    assert score.grad[0, 3:].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="threshold"):
        feasibility_gate(score, threshold=0.0)


def test_diversity_with_weights_counts_each_pair_by_the_product() -> None:
    pred = _parallel_modes([0.0, 3.0, 7.0])
    weights = torch.tensor([[1.0, 0.5, 0.0]], dtype=torch.float64)
    assert diversity_loss(pred, weights).item() == pytest.approx(0.5 * 3.0)
    with pytest.raises(ValueError, match="feasible"):
        diversity_loss(pred, torch.ones(1, 2, dtype=torch.float64))


def _mode_near_the_edge() -> torch.Tensor:
    # Two straight modes in the 10 m square: one along y = 5, one along y = 9.8 (0.2 m from the
    # top edge, inside the 0.5 m margin: offroad 0.3 per point, 1.5 over 5 points, below 2.0).
    xs = torch.arange(3.0, 8.0, dtype=torch.float64)
    modes = [torch.stack([xs, torch.full_like(xs, y)], -1) for y in (5.0, 9.8)]
    return torch.stack(modes).unsqueeze(0)


@pytest.mark.parametrize("gate", ["barrier", "indicator"])
def test_diversity_gate_holds_a_mode_on_the_road(gate: str) -> None:
    area = square_area()
    pred = _mode_near_the_edge().requires_grad_(True)
    objective = AuxiliaryLoss(LossWeights(diversity=1.0), diversity_gate=gate)  # type: ignore[arg-type]
    out = objective(pred, area=area)
    # The value is the paper's in both cases: both modes are feasible, distance 4.8 m.
    assert out.diversity.item() == pytest.approx(4.8)
    out.total.backward()
    assert pred.grad is not None
    grad_y = pred.grad[0, 1, :, 1]
    # Hand computation per point of the outer mode (T = 5): the pair pushes with 1/T = 0.2
    # away from the inner mode (+y); the barrier pulls with distance 4.8 x 1/threshold 0.5 x
    # d(offroad)/dy 1 = 2.4 toward the road. total = -diversity, so its gradient is minus that.
    expected = -0.2 + 2.4 if gate == "barrier" else -0.2
    torch.testing.assert_close(grad_y, torch.full_like(grad_y, expected))
    # One gradient step: the barrier moves the mode inward (lower offroad); the indicator alone
    # pushes it outward, toward the threshold that it then crosses unopposed.
    with torch.no_grad():
        stepped = pred - 0.1 * pred.grad
    before = offroad_loss(pred.detach(), area)[0, 1].item()
    after = offroad_loss(stepped, area)[0, 1].item()
    assert (after < before) if gate == "barrier" else (after > before)


def test_auxiliary_loss_rejects_an_unknown_gate() -> None:
    with pytest.raises(ValueError, match="diversity_gate"):
        AuxiliaryLoss(LossWeights(diversity=1.0), diversity_gate="soft")  # type: ignore[arg-type]


# --- combined objective ------------------------------------------------------------------------


def test_auxiliary_loss_combines_terms() -> None:
    pred = torch.cumsum(torch.randn(2, 3, 6, 2, dtype=torch.float64), 2) + 5
    area, lanes = square_area(2), x_axis_lane(2)
    weights = LossWeights(original=0.5, alpha=2.0, offroad=1.0, direction=3.0, diversity=0.1)
    out = AuxiliaryLoss(weights)(
        pred, area=area, centerlines=lanes, original_loss=torch.tensor(4.0)
    )
    off = offroad_loss(pred, area, reduction="mean")
    direc = direction_consistency_loss(pred, lanes, reduction="mean")
    feasible = feasible_modes(offroad_loss(pred, area))
    div = diversity_loss(pred, feasible, reduction="mean")
    torch.testing.assert_close(out.offroad, off)
    torch.testing.assert_close(out.direction, direc)
    torch.testing.assert_close(out.diversity, div)
    torch.testing.assert_close(out.total, 0.5 * 4.0 + 2.0 * (off + 3.0 * direc - 0.1 * div))


def test_auxiliary_loss_requires_the_maps_it_weights() -> None:
    pred = torch.zeros(1, 1, 2, 2)
    with pytest.raises(ValueError, match="area"):
        AuxiliaryLoss(LossWeights(offroad=1.0))(pred)
    with pytest.raises(ValueError, match="centerlines"):
        AuxiliaryLoss(LossWeights(direction=1.0))(pred)


def test_weights_validation_and_paper_presets() -> None:
    with pytest.raises(ValueError, match=r"weights\.offroad"):
        LossWeights(offroad=-1.0)
    assert paper_weights("nuscenes", "autobots", "all") == LossWeights(1, 1, 333, 100, 6)
    assert paper_weights("av2", "wayformer", "offroad").offroad == 1.0
    with pytest.raises(ValueError, match="known"):
        paper_weights("waymo", "autobots", "offroad")


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pred", "match"),
    [
        (torch.zeros(1, 2, 2), "pred: expected 4 dimensions"),
        (torch.zeros(1, 1, 2, 3), "pred: expected last dimension of size 2"),
        (torch.zeros(1, 1, 2, 2, dtype=torch.int64), "pred: expected a floating dtype"),
        (torch.tensor([[[[float("nan"), 0.0]]]]), "pred: contains NaN"),
        (np.zeros((1, 1, 2, 2)), "pred: expected a torch.Tensor"),
    ],
)
def test_bad_predictions_raise(pred: object, match: str) -> None:
    area = square_area(dtype=torch.float32)
    with pytest.raises(ValueError, match=match):
        offroad_loss(pred, area)  # type: ignore[arg-type]


def test_batch_and_dtype_mismatch_raise() -> None:
    with pytest.raises(ValueError, match="batch size 2 does not match the 1 scenes"):
        offroad_loss(torch.zeros(2, 1, 2, 2, dtype=torch.float64), square_area())
    with pytest.raises(ValueError, match="dtype"):
        offroad_loss(torch.zeros(1, 1, 2, 2, dtype=torch.float32), square_area())
    with pytest.raises(ValueError, match="reduction"):
        offroad_loss(torch.zeros(1, 1, 2, 2, dtype=torch.float64), square_area(), reduction="avg")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="valid"):
        offroad_loss(
            torch.zeros(1, 1, 2, 2, dtype=torch.float64), square_area(), valid=torch.ones(1, 3)
        )
    with pytest.raises(ValueError, match="margin"):
        offroad_loss(torch.zeros(1, 1, 2, 2, dtype=torch.float64), square_area(), margin=-1)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    modes=st.integers(1, 7),
    steps=st.integers(1, 12),
    cap=st.one_of(st.none(), st.floats(0.05, 5.0)),
    weighted=st.booleans(),
)
def test_compiled_diversity_equals_the_tensor_form(
    seed: int,
    modes: int,
    steps: int,
    cap: float | None,
    weighted: bool,
) -> None:
    """The one-pass CPU kernel and the tensor operations: same value, same two gradients."""
    rng = np.random.default_rng(seed)
    pred = torch.as_tensor(rng.normal(0, 2.0, (3, modes, steps, 2)))
    pred[:, :, ::3] = pred[:, :1, ::3]  # coinciding modes at some steps: gradient 0, not NaN
    valid = torch.as_tensor(rng.uniform(size=(3, modes, steps)) < 0.8)
    if weighted:
        feasible = torch.as_tensor(rng.uniform(0, 1, (3, modes)))
    else:
        feasible = torch.as_tensor(rng.uniform(size=(3, modes)) < 0.7)
    results = []
    for backend in ("numba", "torch"):
        p = pred.clone().requires_grad_(True)
        f = feasible.clone().requires_grad_(True) if weighted else feasible
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("ONTRACK_SEARCH_BACKEND", backend)
            value = diversity_loss(p, f, valid=valid, max_distance=cap, reduction="none")
        (value * torch.arange(1.0, 4.0, dtype=value.dtype)).sum().backward()
        results.append((value.detach(), p.grad, f.grad if weighted else None))
    for name, a, b in zip(("value", "pred gradient", "weight gradient"), *results, strict=True):
        if a is None or b is None:
            assert a is None and b is None, name
            continue
        torch.testing.assert_close(a, b, atol=1e-12, rtol=1e-12, msg=name)
