"""Map-compliance metrics of a :class:`~ontrack.metrics.context.MetricContext`.

The paper-compatible values (``offroad``, ``direction``, ``diversity``) are the loss values:
margins included, summed over time, mean over modes. The rates count points or modes with no
margin (``offroad_*``) or against the yaw margin (``wrong_direction_rate``). The Scene Attack
benchmark's SOR and HOR (``top_mode_offroad_point_rate``, ``top_mode_offroad_rate``) score a
single prediction per sample: the most probable mode.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ontrack.losses.diversity import diversity_loss, feasible_modes
from ontrack.metrics.context import MetricContext, MetricResult

__all__ = [
    "direction_metric",
    "direction_mode_values",
    "diversity_metric",
    "offroad_metric",
    "offroad_mode_rate",
    "offroad_mode_values",
    "offroad_point_rate",
    "top_mode_offroad_point_rate",
    "top_mode_offroad_rate",
    "wrong_direction_rate",
]


def _per_mode_mean(per_mode: Tensor, counted: Tensor) -> Tensor:
    """Mean over counted modes of a ``(B, M)`` quantity (0 where none counts)."""
    total = torch.where(counted, per_mode, 0.0).sum(1)
    return total / counted.sum(1).clamp_min(1).to(per_mode.dtype)


def offroad_metric(ctx: MetricContext) -> MetricResult:
    """The offroad loss per mode, mean over the modes it scores."""
    terms = ctx.offroad()
    counted = terms.valid.any(-1)
    return MetricResult(_per_mode_mean(terms.penalty.sum(-1), counted), counted.any(1))


def direction_metric(ctx: MetricContext) -> MetricResult:
    """The direction-consistency loss per mode, mean over the modes it scores."""
    terms = ctx.direction()
    counted = terms.valid.any(-1)
    return MetricResult(_per_mode_mean(terms.cost.sum(-1), counted), counted.any(1))


def diversity_metric(ctx: MetricContext) -> MetricResult:
    """The diversity of the modes, gated by feasibility when the drivable area is given."""
    feasible = None
    if ctx.area is not None:
        terms = ctx.offroad()
        feasible = feasible_modes(terms.penalty.sum(-1), ctx.config.margins.feasibility_threshold)
    valid_modes = (
        torch.ones(ctx.pred.shape[:2], dtype=torch.bool, device=ctx.pred.device)
        if ctx.mode_valid is None
        else ctx.mode_valid
    )
    value = diversity_loss(ctx.pred, feasible, valid=ctx.point_valid)
    defined = valid_modes.any(1)
    return MetricResult(value, defined if ctx.map_valid is None else defined & ctx.map_valid)


def offroad_point_rate(ctx: MetricContext) -> MetricResult:
    """Fraction of the scored points outside the drivable area (no margin)."""
    terms = ctx.offroad()
    outside = (terms.signed_distance > 0) & terms.valid
    count = terms.valid.sum((1, 2))
    rate = outside.sum((1, 2)).to(ctx.pred.dtype) / count.clamp_min(1).to(ctx.pred.dtype)
    return MetricResult(rate, count > 0)


def offroad_mode_rate(ctx: MetricContext) -> MetricResult:
    """Fraction of the scored modes with some point outside the drivable area."""
    terms = ctx.offroad()
    counted = terms.valid.any(-1)
    leaves = ((terms.signed_distance > 0) & terms.valid).any(-1)
    return MetricResult(_per_mode_mean(leaves.to(ctx.pred.dtype), counted), counted.any(1))


def _top_mode_points(ctx: MetricContext) -> tuple[Tensor, Tensor]:
    """``(B, T)`` off-road flags and validity of the points of each sample's most probable mode.

    The most probable mode is the argmax of ``prob`` over the valid modes; of equal
    probabilities the first mode is taken. A point is off the road where its signed distance
    to the drivable area is > 0 (no margin), as in :func:`offroad_point_rate`.
    """
    ctx.require("prob")
    assert ctx.prob is not None
    terms = ctx.offroad()
    prob = ctx.prob
    if ctx.mode_valid is not None:
        prob = torch.where(ctx.mode_valid, prob, -torch.inf)
    top = prob.argmax(1).view(-1, 1, 1).expand(-1, 1, terms.valid.shape[-1])
    valid = terms.valid.gather(1, top).squeeze(1)
    outside = (terms.signed_distance > 0).gather(1, top).squeeze(1) & valid
    return outside, valid


def top_mode_offroad_point_rate(ctx: MetricContext) -> MetricResult:
    """SOR: fraction of the most probable mode's scored points outside the drivable area."""
    outside, valid = _top_mode_points(ctx)
    count = valid.sum(1)
    rate = outside.sum(1).to(ctx.pred.dtype) / count.clamp_min(1).to(ctx.pred.dtype)
    return MetricResult(rate, count > 0)


def top_mode_offroad_rate(ctx: MetricContext) -> MetricResult:
    """HOR: 1 where any scored point of the most probable mode is outside the area, else 0."""
    outside, valid = _top_mode_points(ctx)
    return MetricResult(outside.any(1).to(ctx.pred.dtype), valid.any(1))


def wrong_direction_rate(ctx: MetricContext) -> MetricResult:
    """Fraction of the points with a heading that is off traffic by more than the yaw margin.

    The traffic direction is that of the point's best-matching centreline point.
    """
    terms = ctx.direction()
    scored = terms.heading_defined
    wrong = scored & (terms.yaw_error > ctx.config.margins.yaw_margin)
    count = scored.sum((1, 2))
    rate = wrong.sum((1, 2)).to(ctx.pred.dtype) / count.clamp_min(1).to(ctx.pred.dtype)
    return MetricResult(rate, count > 0)


def offroad_mode_values(ctx: MetricContext) -> MetricResult:
    """``(B, M)`` offroad loss of each mode (summed over time) and the modes it scores."""
    terms = ctx.offroad()
    return MetricResult(terms.penalty.sum(-1), terms.valid.any(-1))


def direction_mode_values(ctx: MetricContext) -> MetricResult:
    """``(B, M)`` direction-consistency loss of each mode and the modes it scores."""
    terms = ctx.direction()
    return MetricResult(terms.cost.sum(-1), terms.valid.any(-1))
