"""Accuracy metrics of a :class:`~ontrack.metrics.context.MetricContext` (the registry's functions).

Each is the per-sample value of its registry entry: the minimum over modes of the average or
final displacement error, the miss indicator at the final step or at every step's largest error
(``miss_threshold`` of the context's config), and brier-minFDE.
"""

from __future__ import annotations

from ontrack.metrics.accuracy import min_ade_of, min_fde_of, miss_of
from ontrack.metrics.context import MetricContext, MetricResult

__all__ = [
    "brier_min_fde_metric",
    "min_ade_metric",
    "min_fde_metric",
    "miss_rate_max_metric",
    "miss_rate_metric",
]


def min_ade_metric(ctx: MetricContext) -> MetricResult:
    """MinADE per sample."""
    return ctx.accuracy(min_ade_of)


def min_fde_metric(ctx: MetricContext) -> MetricResult:
    """MinFDE per sample (the last valid ground-truth step)."""
    return ctx.accuracy(min_fde_of)


def miss_rate_metric(ctx: MetricContext) -> MetricResult:
    """1 where the best final error exceeds the miss threshold, else 0."""
    return ctx.accuracy(lambda e: miss_of(e, ctx.config.miss_threshold, "final"))


def miss_rate_max_metric(ctx: MetricContext) -> MetricResult:
    """1 where every mode's largest error exceeds the miss threshold, else 0 (nuScenes)."""
    return ctx.accuracy(lambda e: miss_of(e, ctx.config.miss_threshold, "max"))


def brier_min_fde_metric(ctx: MetricContext) -> MetricResult:
    """MinFDE plus ``(1 - p)^2`` for the probability ``p`` of the best-FDE mode."""
    return ctx.brier()
