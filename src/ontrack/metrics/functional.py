"""Accuracy and map-compliance metrics as plain functions of batched predictions.

Every metric gives a ``(B,)`` value per sample. A sample that a metric cannot score (no valid
ground truth step, no valid mode, no map) gets 0 there; :func:`compute_metrics` returns the
matching validity mask, and the metric classes of :mod:`ontrack.metrics.classes` leave such
samples out. Mode probabilities must be finite and >= 0; :func:`compute_metrics` also refuses
coordinates beyond :data:`~ontrack._limits.COORDINATE_RANGE` and gives empty results for
``B = 0``.

The metrics themselves are the records of :data:`~ontrack.metrics.registry.METRIC_REGISTRY`;
the single-metric functions live in :mod:`ontrack.metrics.accuracy`. Both are re-exported here
for the importers of this module.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType

import torch
from torch import Tensor

from ontrack._limits import COORDINATE_RANGE
from ontrack._validation import (
    check_mask,
    check_probabilities,
    check_same_batch,
    check_tensor,
)
from ontrack.losses.config import PAPER_MARGINS, MapLossConfig
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines
from ontrack.metrics.accuracy import brier_min_fde, min_ade, min_fde, miss_rate
from ontrack.metrics.config import DEFAULT_MISS_THRESHOLD_M, MetricConfig
from ontrack.metrics.context import MetricContext, MetricFunction, MetricResult
from ontrack.metrics.registry import MAP_METRICS, METRIC_REGISTRY, PAPER_METRICS

__all__ = [
    "MAP_METRICS",
    "METRICS",
    "PAPER_METRICS",
    "PER_MODE_METRICS",
    "MetricResult",
    "brier_min_fde",
    "compute_metrics",
    "min_ade",
    "min_fde",
    "miss_rate",
]

#: Metric name -> function of the shared context (every metric of the registry, in its order).
METRICS: Mapping[str, MetricFunction] = MappingProxyType(
    {name: spec.function for name, spec in METRIC_REGISTRY.items()}
)

#: Metrics that also have a value per mode: name -> ``(B, M)`` values and validity (the mode's
#: loss value summed over time, before the mean over modes that :data:`METRICS` reports).
PER_MODE_METRICS: Mapping[str, MetricFunction] = MappingProxyType(
    {name: s.per_mode for name, s in METRIC_REGISTRY.items() if s.per_mode is not None}
)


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
    miss_threshold: float = DEFAULT_MISS_THRESHOLD_M,
    feasibility_threshold: float = PAPER_MARGINS.feasibility_threshold,
    per_mode: Sequence[str] = (),
) -> dict[str, MetricResult]:
    """Compute metrics by name; map terms shared by several metrics are computed once.

    Metrics (see :data:`~ontrack.metrics.METRIC_REGISTRY`):
        - ``min_ade``, ``min_fde``, ``miss_rate`` (final point), ``miss_rate_max`` (nuScenes
          max-pointwise), ``brier_min_fde``: need ``gt`` (and ``prob``);
        - ``offroad``, ``direction``, ``diversity``: paper-compatible values, i.e. the loss values
          (margins included, summed over time, mean over modes; diversity gated by feasibility
          when ``area`` is given);
        - ``offroad_point_rate`` (fraction of points outside the area, no margin),
          ``offroad_mode_rate`` (fraction of modes with any point outside),
          ``top_mode_offroad_point_rate`` / ``top_mode_offroad_rate`` (SOR / HOR of the
          most probable mode: fraction of its points outside, 1 if any is; need ``prob``),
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
    coordinate within :data:`~ontrack._limits.COORDINATE_RANGE` (100 km) of the frame's
    origin (the agent frame: a ground-truth point of 1e12 m is an error, not a score), ``prob``
    ``(B, M)`` finite and >= 0. An empty batch (``B = 0``) gives empty results: ``(0,)`` values
    and validity (``(0, M)`` per mode), no metric computed.

    The margins and thresholds are the fields of :class:`~ontrack.metrics.MetricConfig`
    (``**config.options()``; the defaults are the paper's).

    Returns:
        name -> :class:`MetricResult` with ``(B,)`` values and validity; for each name ``n`` of
        ``per_mode`` also ``f"{n}_per_mode"`` with ``(B, M)`` values and validity.

    Raises:
        ValueError: for an unknown name, a missing input a requested metric needs, a negative
            probability, a coordinate beyond the range (naming the argument and index) or a
            margin or threshold out of its range (naming the field).
    """
    _check_names(names, per_mode)
    map_valid = _check_inputs(pred, gt, prob, start, map_valid)
    if pred.shape[0] == 0:
        return _empty_results(names, per_mode, pred)
    margins = MapLossConfig(
        offroad_margin, distance_margin, yaw_margin, min_step, feasibility_threshold
    )
    config = MetricConfig(margins, miss_threshold)
    inputs = (gt, prob, area, centerlines, start, gt_valid, mode_valid, map_valid)
    ctx = MetricContext(pred.detach(), *inputs, config)
    with torch.no_grad():
        results = {name: METRICS[name](ctx) for name in names}
        for name in per_mode:
            results[f"{name}_per_mode"] = PER_MODE_METRICS[name](ctx)
        return results


def _check_names(names: Sequence[str], per_mode: Sequence[str]) -> None:
    """Raise a ValueError listing the names that are not metrics (or have no per-mode form)."""
    unknown = [n for n in names if n not in METRICS]
    unknown += [n for n in per_mode if n not in PER_MODE_METRICS]
    if unknown:
        raise ValueError(
            f"names: unknown metrics {unknown}; known: {sorted(METRICS)} "
            f"(per mode: {sorted(PER_MODE_METRICS)})"
        )


def _check_inputs(
    pred: Tensor,
    gt: Tensor | None,
    prob: Tensor | None,
    start: Tensor | None,
    map_valid: Tensor | None,
) -> Tensor | None:
    """Check the inputs every metric shares before any work; return ``map_valid`` checked."""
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
    return map_valid


def _empty_results(
    names: Sequence[str], per_mode: Sequence[str], pred: Tensor
) -> dict[str, MetricResult]:
    """The results of an empty batch: ``(0,)`` values and validity, ``(0, M)`` per mode.

    The map kernels have nothing to reduce over; every metric is simply empty.
    """
    M = pred.shape[1]
    none = torch.zeros(0, M, dtype=torch.bool, device=pred.device)
    empty = MetricResult(pred.new_zeros(0), none[:, 0])
    per_mode_empty = MetricResult(pred.new_zeros(0, M), none)
    return {
        **{name: empty for name in names},
        **{f"{name}_per_mode": per_mode_empty for name in per_mode},
    }
