"""Accuracy and map-compliance metrics: plain functions and torchmetrics classes."""

from ontrack.metrics.classes import (
    BrierMinFDE,
    DirectionConsistency,
    Diversity,
    MinADE,
    MinFDE,
    MissRate,
    Offroad,
    OffroadModeRate,
    OffroadPointRate,
    TrajectoryMetrics,
    WrongDirectionRate,
)
from ontrack.metrics.functional import (
    METRICS,
    PAPER_METRICS,
    PER_MODE_METRICS,
    MetricResult,
    brier_min_fde,
    compute_metrics,
    min_ade,
    min_fde,
    miss_rate,
)

__all__ = [
    "METRICS",
    "PAPER_METRICS",
    "PER_MODE_METRICS",
    "BrierMinFDE",
    "DirectionConsistency",
    "Diversity",
    "MetricResult",
    "MinADE",
    "MinFDE",
    "MissRate",
    "Offroad",
    "OffroadModeRate",
    "OffroadPointRate",
    "TrajectoryMetrics",
    "WrongDirectionRate",
    "brier_min_fde",
    "compute_metrics",
    "min_ade",
    "min_fde",
    "miss_rate",
]
