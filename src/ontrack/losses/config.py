"""The margins of the map losses: one :class:`MapLossConfig` for losses, metrics and training."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["PAPER_MARGINS", "MapLossConfig"]


@dataclass(frozen=True)
class MapLossConfig:
    """Margins and thresholds shared by the offroad, direction and diversity terms.

    The defaults are the paper's. The same object configures the training objective
    (:class:`~ontrack.losses.AuxiliaryLoss`), the metrics
    (``compute_metrics(..., **config.metric_options())``) and the training settings
    (``aux.margins``), so a number is written once.

    Attributes:
        offroad_margin: ``m`` of the offroad loss: metres a point must keep inside the area.
        distance_margin: ``m_d`` of the direction loss: free distance to a centreline point,
            metres.
        yaw_margin: ``m_theta`` of the direction loss: free heading deviation, radians in
            ``[0, pi]``.
        min_step: shortest step, metres, that defines a heading (a stopped vehicle has none).
        feasibility_threshold: offroad score (metre-steps) below which a mode counts for the
            diversity term; > 0.

    Raises:
        ValueError: naming the field, for a negative or non-finite value, a yaw margin above
            pi or a feasibility threshold of 0.
    """

    offroad_margin: float = 0.5
    distance_margin: float = 2.0
    yaw_margin: float = math.pi / 3
    min_step: float = 0.05
    feasibility_threshold: float = 2.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        if self.yaw_margin > math.pi:
            raise ValueError(f"yaw_margin: expected a number in [0, pi], got {self.yaw_margin}")
        if self.feasibility_threshold <= 0:
            raise ValueError(
                f"feasibility_threshold: expected a number > 0, got {self.feasibility_threshold}"
            )

    def metric_options(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~ontrack.metrics.compute_metrics` for these margins."""
        return asdict(self)


#: The paper's margins (0.5 m, 2 m, pi/3, 5 cm, feasibility 2.0).
PAPER_MARGINS = MapLossConfig()
