"""Accuracy and map-compliance metrics: one registry, plain functions and torchmetrics classes.

:data:`METRIC_REGISTRY` holds one :class:`MetricSpec` per metric (function, report label,
unit, direction, whether it reads the map, per-mode form, paper Table I column);
:data:`METRICS`, :data:`MAP_METRICS`, :data:`PER_MODE_METRICS` and :data:`PAPER_METRICS` are
views of it. :class:`MetricConfig` holds the margins and thresholds (defaults written once:
the paper's margins, :data:`DEFAULT_MISS_THRESHOLD_M`).
"""

from typing import TYPE_CHECKING

from ontrack._lazy import lazy_attributes
from ontrack.metrics.registry import (
    MAP_METRICS,
    METRIC_REGISTRY,
    PAPER_METRICS,
    MetricSpec,
    metric_spec,
)

if TYPE_CHECKING:
    from ontrack.metrics.accuracy import brier_min_fde, min_ade, min_fde, miss_rate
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
    from ontrack.metrics.config import (
        DEFAULT_METRIC_CONFIG,
        DEFAULT_MISS_THRESHOLD_M,
        MetricConfig,
    )
    from ontrack.metrics.context import MetricResult
    from ontrack.metrics.functional import METRICS, PER_MODE_METRICS, compute_metrics

__all__ = [
    "DEFAULT_METRIC_CONFIG",
    "DEFAULT_MISS_THRESHOLD_M",
    "MAP_METRICS",
    "METRICS",
    "METRIC_REGISTRY",
    "PAPER_METRICS",
    "PER_MODE_METRICS",
    "BrierMinFDE",
    "DirectionConsistency",
    "Diversity",
    "MetricConfig",
    "MetricResult",
    "MetricSpec",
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
    "metric_spec",
    "min_ade",
    "min_fde",
    "miss_rate",
]

#: Where each name not imported above is defined: the registry's descriptions load without
#: torch (``ontrack report`` reads only them); the functions, configs and torchmetrics classes
#: (torchmetrics alone costs about a second: it loads scipy and matplotlib) on first use.
_SOURCES = {
    **dict.fromkeys(
        ["brier_min_fde", "min_ade", "min_fde", "miss_rate"], "ontrack.metrics.accuracy"
    ),
    **dict.fromkeys(
        ["DEFAULT_METRIC_CONFIG", "DEFAULT_MISS_THRESHOLD_M", "MetricConfig"],
        "ontrack.metrics.config",
    ),
    "MetricResult": "ontrack.metrics.context",
    **dict.fromkeys(
        ["METRICS", "PER_MODE_METRICS", "compute_metrics"], "ontrack.metrics.functional"
    ),
}
_CLASSES = [name for name in __all__ if name not in globals() and name not in _SOURCES]
__getattr__, __dir__ = lazy_attributes(
    __name__, {**_SOURCES, **dict.fromkeys(_CLASSES, "ontrack.metrics.classes")}
)
