"""torchmetrics wrappers: per-sample metrics averaged over valid samples, across processes.

Each metric keeps a sum and a count per name (``dist_reduce_fx="sum"``), so the value after a
distributed sync equals the value of a single process that saw every sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from ontrack.metrics.functional import METRICS, compute_metrics
from ontrack.metrics.registry import PAPER_METRICS, metric_spec


class TrajectoryMetrics(Metric):
    """Several trajectory metrics computed together (shared map terms computed once).

    Args:
        names: metric names from :data:`ontrack.metrics.METRIC_REGISTRY`.
        **options: keyword options of :func:`ontrack.metrics.compute_metrics` (margins,
            thresholds: ``**MetricConfig(...).options()``).

    ``update`` takes the keyword inputs of :func:`~ontrack.metrics.compute_metrics`; ``compute``
    returns ``{name: mean over valid samples}`` (NaN-free: a metric that saw no valid sample
    reports 0 and ``counts()`` tells so).
    """

    total: Tensor
    count: Tensor
    full_state_update = False
    higher_is_better: bool | None = None
    is_differentiable = False

    def __init__(self, names: Sequence[str] = PAPER_METRICS, **options: Any) -> None:
        super().__init__()
        unknown = [n for n in names if n not in METRICS]
        if unknown:
            raise ValueError(f"names: unknown metrics {unknown}; known: {sorted(METRICS)}")
        self.names = tuple(names)
        self.options = options
        self.add_state(
            "total", default=torch.zeros(len(self.names), dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state(
            "count", default=torch.zeros(len(self.names), dtype=torch.float64), dist_reduce_fx="sum"
        )

    def update(self, pred: Tensor, **inputs: Any) -> None:
        """Add a batch; ``inputs`` are those of :func:`~ontrack.metrics.compute_metrics`."""
        results = compute_metrics(self.names, pred, **inputs, **self.options)
        totals = []
        counts = []
        for name in self.names:
            value, valid = results[name]
            totals.append(torch.where(valid, value, 0.0).sum().to(torch.float64))
            counts.append(valid.sum().to(torch.float64))
        self.total += torch.stack(totals).to(self.total.device)
        self.count += torch.stack(counts).to(self.count.device)

    def compute(self) -> dict[str, Tensor]:
        """Mean of each metric over the valid samples seen so far."""
        mean = self.total / self.count.clamp_min(1)
        return {name: mean[i] for i, name in enumerate(self.names)}

    def counts(self) -> dict[str, int]:
        """Number of valid samples behind each metric."""
        return {name: int(self.count[i]) for i, name in enumerate(self.names)}


def _single(name: str, class_name: str) -> type[TrajectoryMetrics]:
    """A one-metric subclass whose ``compute`` returns a tensor instead of a dict.

    Its docstring, unit and ``higher_is_better`` are the registry's
    (:func:`~ontrack.metrics.registry.metric_spec`).
    """
    spec = metric_spec(name)

    class _One(TrajectoryMetrics):
        def __init__(self, **options: Any) -> None:
            super().__init__((name,), **options)

        def compute(self) -> Tensor:  # type: ignore[override]
            return super().compute()[name]

    _One.__name__ = _One.__qualname__ = class_name
    _One.__doc__ = (
        f"{spec.description} Mean over valid samples ({spec.unit}); ``{name}`` of the registry."
    )
    _One.higher_is_better = spec.higher_is_better
    return _One


MinADE = _single("min_ade", "MinADE")
MinFDE = _single("min_fde", "MinFDE")
MissRate = _single("miss_rate", "MissRate")
BrierMinFDE = _single("brier_min_fde", "BrierMinFDE")
Offroad = _single("offroad", "Offroad")
DirectionConsistency = _single("direction", "DirectionConsistency")
Diversity = _single("diversity", "Diversity")
OffroadPointRate = _single("offroad_point_rate", "OffroadPointRate")
OffroadModeRate = _single("offroad_mode_rate", "OffroadModeRate")
WrongDirectionRate = _single("wrong_direction_rate", "WrongDirectionRate")
