"""Margins and thresholds of the metrics: one :class:`MetricConfig`, its defaults written once."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ontrack.losses.config import PAPER_MARGINS, MapLossConfig

__all__ = ["DEFAULT_METRIC_CONFIG", "DEFAULT_MISS_THRESHOLD_M", "MetricConfig"]

#: Final-point distance, metres, beyond which a sample is a miss (Argoverse's and nuScenes' 2 m).
DEFAULT_MISS_THRESHOLD_M = 2.0


@dataclass(frozen=True)
class MetricConfig:
    """Everything that parameterises the metrics besides their inputs.

    Attributes:
        margins: the margins of the map losses, which the map metrics report (the training
            objective's own :class:`~ontrack.losses.MapLossConfig`, so that a validation value
            is the objective's term).
        miss_threshold: final-point (``miss_rate``) or largest pointwise (``miss_rate_max``)
            error, metres, beyond which a sample is a miss; > 0.

    Raises:
        ValueError: naming ``miss_threshold`` when it is not a finite number > 0.
    """

    margins: MapLossConfig = PAPER_MARGINS
    miss_threshold: float = DEFAULT_MISS_THRESHOLD_M

    def __post_init__(self) -> None:
        value = self.miss_threshold
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not (number and math.isfinite(value) and value > 0):
            raise ValueError(f"miss_threshold: expected a finite number > 0, got {value!r}")

    def options(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~ontrack.metrics.compute_metrics` for this config.

        The same keywords configure :class:`~ontrack.metrics.TrajectoryMetrics`.
        """
        return {**self.margins.metric_options(), "miss_threshold": self.miss_threshold}

    def to_dict(self) -> dict[str, float]:
        """The flat record an evaluation's summary keeps (``settings.metric_options``).

        The margins by their names and ``miss_threshold`` (metres), in the order evaluation
        summaries have always had them (``miss_threshold`` before ``feasibility_threshold``).
        """
        margins = self.margins.metric_options()
        feasibility = margins.pop("feasibility_threshold")
        return {
            **margins,
            "miss_threshold": self.miss_threshold,
            "feasibility_threshold": feasibility,
        }


#: The paper's margins and the 2 m miss radius.
DEFAULT_METRIC_CONFIG = MetricConfig()
