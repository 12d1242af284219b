"""Accuracy and map-compliance metrics as plain functions of batched predictions.

Every function returns a ``(B,)`` tensor. A sample that a metric cannot score (no valid ground
truth step, no valid mode, no map) gets 0 there; :func:`compute_metrics` returns the matching
validity mask, and the metric classes of :mod:`ontrack.metrics.classes` leave such samples out.
Mode probabilities must be finite and >= 0; :func:`compute_metrics` also refuses coordinates
beyond :data:`~ontrack._validation.COORDINATE_RANGE` and gives empty results for ``B = 0``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from ontrack._validation import (
    COORDINATE_RANGE,
    check_mask,
    check_prediction,
    check_probabilities,
    check_same_batch,
    check_tensor,
)
from ontrack.geometry import safe_norm
from ontrack.losses.config import PAPER_MARGINS, MapLossConfig
from ontrack.losses.direction import DirectionTerms, direction_terms
from ontrack.losses.diversity import diversity_loss, feasible_modes
from ontrack.losses.offroad import OffroadTerms, offroad_terms
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines


class MetricResult(NamedTuple):
    """A per-sample metric value with the samples it is defined for.

    Attributes:
        value: ``(B,)`` values (0 where not valid).
        valid: ``(B,)`` bool.
    """

    value: Tensor
    valid: Tensor


class _Errors(NamedTuple):
    """Displacements ``(B, M, T)`` with step, mode and sample validity, shared by the metrics."""

    error: Tensor
    steps: Tensor
    modes: Tensor
    valid: Tensor


def _accuracy_inputs(
    pred: Tensor, gt: Tensor, gt_valid: Tensor | None, mode_valid: Tensor | None
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Validate; return ``error (B, M, T)``, ``gt_valid``, ``mode_valid`` and sample validity."""
    check_prediction(pred, None)
    check_tensor("gt", gt, ndim=3, last_dim=2)
    B, M, T, _ = pred.shape
    if tuple(gt.shape[:2]) != (B, T):
        raise ValueError(f"gt: expected shape ({B}, {T}, 2) to match pred, got {tuple(gt.shape)}")
    steps = check_mask("gt_valid", gt_valid, (B, T), pred.device)
    modes = check_mask("mode_valid", mode_valid, (B, M), pred.device)
    error = safe_norm(pred - gt.unsqueeze(1).to(pred.dtype))
    sample_valid = steps.any(1) & modes.any(1)
    return error, steps, modes, sample_valid


def _last_valid_step(steps: Tensor) -> Tensor:
    """``(B,)`` index of the last valid step (0 when none)."""
    T = steps.shape[1]
    positions = torch.arange(T, device=steps.device).expand_as(steps)
    return torch.where(steps, positions, -1).amax(1).clamp_min(0)


def _final_errors(error: Tensor, steps: Tensor) -> Tensor:
    """``(B, M)`` displacement at the last valid ground-truth step."""
    last = _last_valid_step(steps)
    return error.gather(2, last.view(-1, 1, 1).expand(-1, error.shape[1], 1)).squeeze(2)


def _min_over_modes(values: Tensor, modes: Tensor) -> tuple[Tensor, Tensor]:
    masked = torch.where(modes, values, torch.inf)
    best, index = masked.min(1)
    return torch.where(torch.isfinite(best), best, 0.0), index


def min_ade(
    pred: Tensor, gt: Tensor, gt_valid: Tensor | None = None, mode_valid: Tensor | None = None
) -> Tensor:
    """Minimum over modes of the average displacement error (metres).

    Args:
        pred: ``(B, M, T, 2)`` predictions.
        gt: ``(B, T, 2)`` ground truth in the same frame.
        gt_valid: optional ``(B, T)`` ground-truth validity; the average runs over valid steps.
        mode_valid: optional ``(B, M)`` modes that count.

    Returns:
        ``(B,)``; 0 for samples without a valid step or mode.
    """
    return _min_ade(_Errors(*_accuracy_inputs(pred, gt, gt_valid, mode_valid)))


def _min_ade(e: _Errors) -> Tensor:
    w = e.steps.unsqueeze(1).to(e.error.dtype)
    ade = (e.error * w).sum(2) / w.sum(2).clamp_min(1)
    return _min_over_modes(ade, e.modes)[0]


def min_fde(
    pred: Tensor, gt: Tensor, gt_valid: Tensor | None = None, mode_valid: Tensor | None = None
) -> Tensor:
    """Minimum over modes of the displacement at the last valid ground-truth step (metres)."""
    return _min_fde(_Errors(*_accuracy_inputs(pred, gt, gt_valid, mode_valid)))


def _min_fde(e: _Errors) -> Tensor:
    return _min_over_modes(_final_errors(e.error, e.steps), e.modes)[0]


def miss_rate(
    pred: Tensor,
    gt: Tensor,
    threshold: float = 2.0,
    gt_valid: Tensor | None = None,
    mode_valid: Tensor | None = None,
    *,
    variant: str = "final",
) -> Tensor:
    """Per-sample miss indicator (1.0 = miss); its batch mean is the miss rate.

    Args:
        pred: ``(B, M, T, 2)``.
        gt: ``(B, T, 2)``.
        threshold: metres.
        gt_valid: optional ``(B, T)``.
        mode_valid: optional ``(B, M)``.
        variant: ``"final"`` (Argoverse: the best-FDE mode's final error exceeds ``threshold``)
            or ``"max"`` (nuScenes: every mode's largest pointwise error over valid steps
            exceeds ``threshold``).
    """
    if variant not in ("final", "max"):
        raise ValueError(f"variant: expected 'final' or 'max', got {variant!r}")
    return _miss(_Errors(*_accuracy_inputs(pred, gt, gt_valid, mode_valid)), threshold, variant)


def _miss(e: _Errors, threshold: float, variant: str) -> Tensor:
    if variant == "final":
        per_mode = _final_errors(e.error, e.steps)
    else:
        per_mode = torch.where(e.steps.unsqueeze(1), e.error, 0.0).amax(2)
    return (_min_over_modes(per_mode, e.modes)[0] > threshold).to(e.error.dtype)


def brier_min_fde(
    pred: Tensor,
    gt: Tensor,
    prob: Tensor,
    gt_valid: Tensor | None = None,
    mode_valid: Tensor | None = None,
) -> Tensor:
    """The minFDE plus ``(1 - p)^2`` for the probability ``p`` of the best-FDE mode.

    Args:
        pred: ``(B, M, T, 2)``.
        gt: ``(B, T, 2)``.
        prob: ``(B, M)`` mode probabilities (not renormalised), finite and >= 0.
        gt_valid: optional ``(B, T)``.
        mode_valid: optional ``(B, M)``.

    Raises:
        ValueError: for a negative or non-finite probability, or a shape other than ``(B, M)``.
    """
    return _brier(_Errors(*_accuracy_inputs(pred, gt, gt_valid, mode_valid)), prob)


def _brier(e: _Errors, prob: Tensor) -> Tensor:
    check_probabilities("prob", prob, tuple(e.modes.shape))
    best, index = _min_over_modes(_final_errors(e.error, e.steps), e.modes)
    p = prob.to(e.error.dtype).gather(1, index.unsqueeze(1)).squeeze(1)
    return best + (1 - p) ** 2


def _per_mode_mean(per_mode: Tensor, counted: Tensor) -> Tensor:
    """Mean over counted modes of a ``(B, M)`` quantity (0 where none counts)."""
    total = torch.where(counted, per_mode, 0.0).sum(1)
    return total / counted.sum(1).clamp_min(1).to(per_mode.dtype)


@dataclass
class _Context:
    """Inputs of :func:`compute_metrics`, with the shared map terms computed once."""

    pred: Tensor
    gt: Tensor | None
    prob: Tensor | None
    area: OrientedBoundary | None
    centerlines: Centerlines | None
    start: Tensor | None
    gt_valid: Tensor | None
    mode_valid: Tensor | None
    map_valid: Tensor | None
    margins: MapLossConfig
    miss_threshold: float
    _offroad: OffroadTerms | None = None
    _direction: DirectionTerms | None = None
    _errors: _Errors | None = None

    def require(self, what: str) -> None:
        if getattr(self, what) is None:
            raise ValueError(f"{what}: required by the requested metrics but not given")

    @property
    def point_valid(self) -> Tensor | None:
        """Points the map terms score: valid modes of samples whose map metrics are defined."""
        modes = self.mode_valid
        if self.map_valid is not None:
            samples = self.map_valid.view(-1, 1)
            modes = samples if modes is None else modes & samples
        return None if modes is None else modes.unsqueeze(-1)

    def offroad(self) -> OffroadTerms:
        if self._offroad is None:
            self.require("area")
            assert self.area is not None
            self._offroad = offroad_terms(
                self.pred, self.area, self.margins.offroad_margin, valid=self.point_valid
            )
        return self._offroad

    def direction(self) -> DirectionTerms:
        if self._direction is None:
            self.require("centerlines")
            assert self.centerlines is not None
            self._direction = direction_terms(
                self.pred,
                self.centerlines,
                self.start,
                self.margins,
                valid=self.point_valid,
            )
        return self._direction

    def errors(self) -> _Errors:
        if self._errors is None:
            self.require("gt")
            assert self.gt is not None
            self._errors = _Errors(
                *_accuracy_inputs(self.pred, self.gt, self.gt_valid, self.mode_valid)
            )
        return self._errors

    def accuracy(self, fn: Callable[[_Errors], Tensor]) -> MetricResult:
        errors = self.errors()
        return MetricResult(fn(errors), errors.valid)

    def brier(self) -> MetricResult:
        self.require("prob")
        assert self.prob is not None
        prob = self.prob
        return self.accuracy(lambda e: _brier(e, prob))


def _offroad_metric(ctx: _Context) -> MetricResult:
    terms = ctx.offroad()
    counted = terms.valid.any(-1)
    return MetricResult(_per_mode_mean(terms.penalty.sum(-1), counted), counted.any(1))


def _direction_metric(ctx: _Context) -> MetricResult:
    terms = ctx.direction()
    counted = terms.valid.any(-1)
    return MetricResult(_per_mode_mean(terms.cost.sum(-1), counted), counted.any(1))


def _diversity_metric(ctx: _Context) -> MetricResult:
    feasible = None
    if ctx.area is not None:
        terms = ctx.offroad()
        feasible = feasible_modes(terms.penalty.sum(-1), ctx.margins.feasibility_threshold)
    valid_modes = (
        torch.ones(ctx.pred.shape[:2], dtype=torch.bool, device=ctx.pred.device)
        if ctx.mode_valid is None
        else ctx.mode_valid
    )
    value = diversity_loss(ctx.pred, feasible, valid=ctx.point_valid)
    defined = valid_modes.any(1)
    return MetricResult(value, defined if ctx.map_valid is None else defined & ctx.map_valid)


def _offroad_point_rate(ctx: _Context) -> MetricResult:
    terms = ctx.offroad()
    outside = (terms.signed_distance > 0) & terms.valid
    count = terms.valid.sum((1, 2))
    rate = outside.sum((1, 2)).to(ctx.pred.dtype) / count.clamp_min(1).to(ctx.pred.dtype)
    return MetricResult(rate, count > 0)


def _offroad_mode_rate(ctx: _Context) -> MetricResult:
    terms = ctx.offroad()
    counted = terms.valid.any(-1)
    leaves = ((terms.signed_distance > 0) & terms.valid).any(-1)
    return MetricResult(_per_mode_mean(leaves.to(ctx.pred.dtype), counted), counted.any(1))


def _wrong_direction_rate(ctx: _Context) -> MetricResult:
    terms = ctx.direction()
    scored = terms.heading_defined
    wrong = scored & (terms.yaw_error > ctx.margins.yaw_margin)
    count = scored.sum((1, 2))
    rate = wrong.sum((1, 2)).to(ctx.pred.dtype) / count.clamp_min(1).to(ctx.pred.dtype)
    return MetricResult(rate, count > 0)


#: Metric name -> function of the shared context. Names are what configs and reports use.
METRICS: dict[str, Callable[[_Context], MetricResult]] = {
    "min_ade": lambda c: c.accuracy(_min_ade),
    "min_fde": lambda c: c.accuracy(_min_fde),
    "miss_rate": lambda c: c.accuracy(lambda e: _miss(e, c.miss_threshold, "final")),
    "miss_rate_max": lambda c: c.accuracy(lambda e: _miss(e, c.miss_threshold, "max")),
    "brier_min_fde": lambda c: c.brier(),
    "offroad": _offroad_metric,
    "direction": _direction_metric,
    "diversity": _diversity_metric,
    "offroad_point_rate": _offroad_point_rate,
    "offroad_mode_rate": _offroad_mode_rate,
    "wrong_direction_rate": _wrong_direction_rate,
}


#: The metrics that read the map: not defined where ``compute_metrics``' ``map_valid`` is False.
MAP_METRICS = (
    "offroad",
    "direction",
    "diversity",
    "offroad_point_rate",
    "offroad_mode_rate",
    "wrong_direction_rate",
)


def _offroad_modes(ctx: _Context) -> MetricResult:
    terms = ctx.offroad()
    return MetricResult(terms.penalty.sum(-1), terms.valid.any(-1))


def _direction_modes(ctx: _Context) -> MetricResult:
    terms = ctx.direction()
    return MetricResult(terms.cost.sum(-1), terms.valid.any(-1))


#: Metrics that also have a value per mode: name -> ``(B, M)`` values and validity (the mode's
#: loss value summed over time, before the mean over modes that :data:`METRICS` reports).
PER_MODE_METRICS: dict[str, Callable[[_Context], MetricResult]] = {
    "offroad": _offroad_modes,
    "direction": _direction_modes,
}

#: The paper's Table I columns.
PAPER_METRICS = ("min_ade", "min_fde", "miss_rate", "offroad", "direction", "diversity")


def compute_metrics(
    names: Sequence[str],
    pred: Tensor,
    *,
    gt: Tensor | None = None,
    prob: Tensor | None = None,
    area: OrientedBoundary | None = None,
    centerlines: Centerlines | None = None,
    start: Tensor | None = None,
    gt_valid: Tensor | None = None,
    mode_valid: Tensor | None = None,
    map_valid: Tensor | None = None,
    offroad_margin: float = PAPER_MARGINS.offroad_margin,
    distance_margin: float = PAPER_MARGINS.distance_margin,
    yaw_margin: float = PAPER_MARGINS.yaw_margin,
    min_step: float = PAPER_MARGINS.min_step,
    miss_threshold: float = 2.0,
    feasibility_threshold: float = PAPER_MARGINS.feasibility_threshold,
    per_mode: Sequence[str] = (),
) -> dict[str, MetricResult]:
    """Compute metrics by name; map terms shared by several metrics are computed once.

    Metrics (see :data:`METRICS`):
        - ``min_ade``, ``min_fde``, ``miss_rate`` (final point), ``miss_rate_max`` (nuScenes
          max-pointwise), ``brier_min_fde``: need ``gt`` (and ``prob``);
        - ``offroad``, ``direction``, ``diversity``: paper-compatible values, i.e. the loss values
          (margins included, summed over time, mean over modes; diversity gated by feasibility
          when ``area`` is given);
        - ``offroad_point_rate`` (fraction of points outside the area, no margin),
          ``offroad_mode_rate`` (fraction of modes with any point outside),
          ``wrong_direction_rate`` (fraction of points with a heading whose best-matching
          centreline point differs in direction by more than ``yaw_margin``).

    ``per_mode`` names metrics of :data:`PER_MODE_METRICS` whose per-mode values are wanted
    too (``offroad``, ``direction``); they share the map terms of the per-sample metrics.

    ``map_valid`` (``(B,)`` bool, e.g. :attr:`~ontrack.data.batch.AgentBatch.map_target`) marks
    the samples whose map metrics are defined: the :data:`MAP_METRICS` (``diversity`` too: its
    gate is the drivable area) and the per-mode values are not valid elsewhere (a pedestrian
    on the pavement is not off road); the accuracy metrics are not affected. None: every
    sample.

    Inputs are checked before any work: ``pred`` and ``gt`` must be finite with every
    coordinate within :data:`~ontrack._validation.COORDINATE_RANGE` (100 km) of the frame's
    origin (the agent frame: a ground-truth point of 1e12 m is an error, not a score), ``prob``
    ``(B, M)`` finite and >= 0. An empty batch (``B = 0``) gives empty results: ``(0,)`` values
    and validity (``(0, M)`` per mode), no metric computed.

    Returns:
        name -> :class:`MetricResult` with ``(B,)`` values and validity; for each name ``n`` of
        ``per_mode`` also ``f"{n}_per_mode"`` with ``(B, M)`` values and validity.

    Raises:
        ValueError: for an unknown name, a missing input a requested metric needs, a negative
            probability or a coordinate beyond the range (naming the argument and index).
    """
    unknown = [n for n in names if n not in METRICS]
    unknown += [n for n in per_mode if n not in PER_MODE_METRICS]
    if unknown:
        raise ValueError(
            f"names: unknown metrics {unknown}; known: {sorted(METRICS)} "
            f"(per mode: {sorted(PER_MODE_METRICS)})"
        )
    check_tensor("pred", pred, ndim=4, last_dim=2, bound=COORDINATE_RANGE)
    B, M = pred.shape[:2]
    if gt is not None:
        check_tensor("gt", gt, ndim=3, last_dim=2, bound=COORDINATE_RANGE)
    if prob is not None:
        check_probabilities("prob", prob, (B, M))
    if start is not None:
        check_same_batch("start", start, B, "pred")
    if map_valid is not None:
        map_valid = check_mask("map_valid", map_valid, (B,), pred.device)
    if B == 0:
        # The map kernels have nothing to reduce over; every metric is simply empty.
        none = torch.zeros(0, M, dtype=torch.bool, device=pred.device)
        empty = MetricResult(pred.new_zeros(0), none[:, 0])
        per_mode_empty = MetricResult(pred.new_zeros(0, M), none)
        return {
            **{name: empty for name in names},
            **{f"{name}_per_mode": per_mode_empty for name in per_mode},
        }
    ctx = _Context(
        pred.detach(),
        gt,
        prob,
        area,
        centerlines,
        start,
        gt_valid,
        mode_valid,
        map_valid,
        MapLossConfig(offroad_margin, distance_margin, yaw_margin, min_step, feasibility_threshold),
        miss_threshold,
    )
    with torch.no_grad():
        results = {name: METRICS[name](ctx) for name in names}
        for name in per_mode:
            results[f"{name}_per_mode"] = PER_MODE_METRICS[name](ctx)
        return results
