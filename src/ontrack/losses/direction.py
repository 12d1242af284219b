"""Direction-consistency loss: every predicted mode follows the traffic direction."""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import torch
from torch import Tensor, nn

from ontrack._validation import check_prediction, check_same_batch, check_tensor, to_map_dtype
from ontrack.geometry import direction_costs, direction_sums, gather_elements
from ontrack.geometry.frames import wrap_angle
from ontrack.losses.config import PAPER_MARGINS, MapLossConfig
from ontrack.losses.reduction import Reduction, check_reduction, reduce
from ontrack.maps.centerlines import Centerlines


class Headings(NamedTuple):
    """Heading of every predicted point, see :func:`step_headings`.

    Attributes:
        heading: ``(B, M, T)`` radians, direction of the step into each point (0 where undefined).
        defined: ``(B, M, T)`` True where the step is at least ``min_step`` long and both of its
            ends are valid.
    """

    heading: Tensor
    defined: Tensor


def step_headings(
    pred: Tensor,
    valid: Tensor,
    start: Tensor | None = None,
    min_step: float = PAPER_MARGINS.min_step,
) -> Headings:
    """Headings of predicted points from their displacement.

    The heading of point ``t`` is the direction of the step from point ``t - 1``; the first step
    starts at ``start`` (the agent's current position, ``(B, 2)``). Without ``start`` the first
    point takes the second step's heading. A step shorter than ``min_step`` metres (a stopped
    vehicle) has no heading; its gradient is exactly 0, never NaN.

    Args:
        pred: ``(B, M, T, 2)``.
        valid: ``(B, M, T)`` validity of the points.
        start: optional ``(B, 2)`` current positions.
        min_step: shortest step, metres, that defines a heading.
    """
    B, M, T, _ = pred.shape
    if start is not None:
        check_tensor("start", start, ndim=2, last_dim=2)
        check_same_batch("start", start, B, "pred")
        origin = start.to(pred.dtype).view(B, 1, 1, 2).expand(B, M, 1, 2)
        steps = pred - torch.cat([origin, pred[:, :, :-1]], 2)
        step_valid = valid & torch.cat([valid[:, :, :1], valid[:, :, :-1]], 2)
    elif T >= 2:
        diff = pred[:, :, 1:] - pred[:, :, :-1]
        steps = torch.cat([diff[:, :, :1], diff], 2)
        pair_valid = valid[:, :, 1:] & valid[:, :, :-1]
        step_valid = torch.cat([pair_valid[:, :, :1], pair_valid], 2) & valid
    else:
        zeros = torch.zeros_like(pred[..., 0])
        return Headings(zeros, torch.zeros_like(valid))
    length_sq = (steps * steps).sum(-1)
    defined = step_valid & (length_sq >= min_step * min_step)
    # Scalars (not a host tensor) for the undefined steps: works on any device, no copy.
    safe_x = torch.where(defined, steps[..., 0], 1.0)
    safe_y = torch.where(defined, steps[..., 1], 0.0)
    heading = torch.where(defined, torch.atan2(safe_y, safe_x), 0.0)
    return Headings(heading, defined)


class DirectionTerms(NamedTuple):
    """Per-point pieces of the direction-consistency loss.

    Attributes:
        cost: ``(B, M, T)`` ``min_c delta(c, p)``; 0 where not valid.
        yaw_error: ``(B, M, T)`` ``|wrap(yaw_c - heading)|`` at the minimising centreline point
            (0 where the heading is undefined).
        heading_defined: ``(B, M, T)`` points that have a heading.
        valid: ``(B, M, T)`` points that count (valid input in a scene with centrelines).
        scene_valid: ``(B,)`` scenes that have centrelines.
        centerline_index: ``(B, M, T)`` index of the minimising centreline point.
    """

    cost: Tensor
    yaw_error: Tensor
    heading_defined: Tensor
    valid: Tensor
    scene_valid: Tensor
    centerline_index: Tensor


def direction_terms(
    pred: Tensor,
    centerlines: Centerlines,
    start: Tensor | None = None,
    margins: MapLossConfig = PAPER_MARGINS,
    *,
    valid: Tensor | None = None,
) -> DirectionTerms:
    """Per-point direction-consistency costs, see :func:`direction_consistency_loss`.

    ``margins`` gives ``distance_margin``, ``yaw_margin`` and ``min_step``.
    """
    pred, mask = _check_inputs(pred, centerlines, valid)
    return _terms(pred, mask, centerlines, start, margins)


def _check_inputs(
    pred: Tensor, centerlines: Centerlines, valid: Tensor | None
) -> tuple[Tensor, Tensor]:
    """Validate the direction arguments; return ``pred`` in the centrelines' dtype and the mask.

    float16 / bfloat16 predictions (mixed precision) are cast to the map's dtype, see
    :func:`ontrack._validation.to_map_dtype`.
    """
    pred, mask = check_prediction(pred, valid)
    check_same_batch("pred", pred, centerlines.batch_size, "the centrelines")
    return to_map_dtype("pred", pred, centerlines.dtype, "the centrelines"), mask


def _terms(
    pred: Tensor,
    mask: Tensor,
    centerlines: Centerlines,
    start: Tensor | None,
    margins: MapLossConfig,
) -> DirectionTerms:
    """:func:`direction_terms` of checked inputs."""
    B, M, T, _ = pred.shape
    headings = step_headings(pred, mask, start, margins.min_step)
    # The heading's gradient goes back to the neighbouring points through step_headings.
    costs = direction_costs(
        pred.reshape(B, M * T, 2),
        headings.heading.reshape(B, M * T),
        headings.defined.reshape(B, M * T),
        mask.reshape(B, M * T),
        centerlines.points,
        centerlines.yaw,
        centerlines.mask,
        dead_zone=margins.distance_margin,
        margin=margins.yaw_margin,
    )
    yaw_c = gather_elements(centerlines.yaw, costs.element).reshape(B, M, T)
    yaw_error = torch.where(headings.defined, wrap_angle(yaw_c - headings.heading).abs(), 0.0)
    found = costs.found.reshape(B, M, T)
    return DirectionTerms(
        cost=costs.cost.reshape(B, M, T),
        yaw_error=torch.where(found, yaw_error, 0.0),
        heading_defined=headings.defined & found,
        valid=found,
        scene_valid=centerlines.has_points,
        centerline_index=costs.element.reshape(B, M, T),
    )


def direction_consistency_loss(
    pred: Tensor,
    centerlines: Centerlines,
    start: Tensor | None = None,
    distance_margin: float = PAPER_MARGINS.distance_margin,
    yaw_margin: float = PAPER_MARGINS.yaw_margin,
    min_step: float = PAPER_MARGINS.min_step,
    *,
    valid: Tensor | None = None,
    reduction: Reduction = "none",
) -> Tensor:
    """Direction-consistency loss of every predicted mode.

    For each predicted point ``p`` with heading ``gamma`` (direction of the step into it, see
    :func:`step_headings`), the cost is the minimum over all centreline points ``c = (x, y,
    theta)``, connectors included, of
    ``max(|p - c| - distance_margin, 0) + max(|wrap(theta - gamma)| - yaw_margin, 0)``; it is
    summed over time. A point without a heading (step shorter than ``min_step``) only pays the
    distance part. Matching any centreline point, not only the nearest one, lets a point at an
    intersection pick the lane whose direction it follows.

    Args:
        pred: ``(B, M, T, 2)`` predicted positions, same frame and dtype as ``centerlines`` (or
            float16 / bfloat16, computed in the map's dtype: mixed precision).
        centerlines: :class:`~ontrack.Centerlines` of ``B`` scenes.
        start: optional ``(B, 2)`` current position of the agent (heading of the first step);
            it is differentiated through only when it requires a gradient (then the loss takes
            the per-point path with autograd instead of the one compiled pass).
        distance_margin: metres of free lateral offset from a centreline point.
        yaw_margin: radians of free heading deviation.
        min_step: shortest step, metres, that defines a heading.
        valid: optional boolean mask broadcastable to ``(B, M, T)``.
        reduction: ``"none"`` -> ``(B, M)``; ``"sum"``; ``"mean"`` over valid modes of scenes
            with centrelines.

    Returns:
        The loss (units: metres plus radians, per step, summed over time). Scenes without
        centrelines contribute 0 and are left out of the mean.
    """
    check_reduction(reduction)
    pred, mask = _check_inputs(pred, centerlines, valid)
    if start is not None:
        check_tensor("start", start, ndim=2, last_dim=2)
        check_same_batch("start", start, pred.shape[0], "pred")
    margins = replace(
        PAPER_MARGINS, distance_margin=distance_margin, yaw_margin=yaw_margin, min_step=min_step
    )
    return checked_direction_loss(pred, mask, centerlines, start, margins, reduction)


def checked_direction_loss(
    pred: Tensor,
    mask: Tensor,
    centerlines: Centerlines,
    start: Tensor | None,
    margins: MapLossConfig,
    reduction: Reduction,
) -> Tensor:
    """:func:`direction_consistency_loss` of inputs already checked.

    ``pred`` is in the centrelines' dtype, ``mask`` its ``(B, M, T)`` validity and ``start``
    checked (the combined objective checks the predictions once for its terms); ``margins``
    gives ``distance_margin``, ``yaw_margin`` and ``min_step``.
    """
    if start is None or not start.requires_grad:
        # One compiled pass where the backend has one: headings, search, hinges, sum over time
        # and the gradient (it gives ``start`` none).
        fused = direction_sums(
            pred,
            mask,
            start,
            centerlines.points,
            centerlines.yaw,
            centerlines.mask,
            min_step=margins.min_step,
            dead_zone=margins.distance_margin,
            margin=margins.yaw_margin,
        )
        if fused is not None:
            return reduce(*fused, reduction)
    terms = _terms(pred, mask, centerlines, start, margins)
    return reduce(terms.cost.sum(-1), terms.valid.any(-1), reduction)


class DirectionConsistencyLoss(nn.Module):
    """Module form of :func:`direction_consistency_loss`."""

    def __init__(
        self,
        distance_margin: float = PAPER_MARGINS.distance_margin,
        yaw_margin: float = PAPER_MARGINS.yaw_margin,
        min_step: float = PAPER_MARGINS.min_step,
        reduction: Reduction = "mean",
    ) -> None:
        super().__init__()
        check_reduction(reduction)
        self.distance_margin = distance_margin
        self.yaw_margin = yaw_margin
        self.min_step = min_step
        self.reduction: Reduction = reduction

    def forward(
        self,
        pred: Tensor,
        centerlines: Centerlines,
        start: Tensor | None = None,
        *,
        valid: Tensor | None = None,
    ) -> Tensor:
        """See :func:`direction_consistency_loss`."""
        return direction_consistency_loss(
            pred,
            centerlines,
            start,
            self.distance_margin,
            self.yaw_margin,
            self.min_step,
            valid=valid,
            reduction=self.reduction,
        )
