"""What every metric reads: the inputs of one :func:`~ontrack.metrics.compute_metrics` call.

The map terms (offroad, direction) and the displacements are computed on first use and shared
by every metric that needs them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from torch import Tensor

from ontrack.losses.direction import DirectionTerms, direction_terms
from ontrack.losses.offroad import OffroadTerms, offroad_terms
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines
from ontrack.metrics.accuracy import DisplacementErrors, brier_of, displacement_errors
from ontrack.metrics.config import MetricConfig

__all__ = ["MetricContext", "MetricFunction", "MetricResult"]


class MetricResult(NamedTuple):
    """A per-sample metric value with the samples it is defined for.

    Attributes:
        value: ``(B,)`` values (0 where not valid); ``(B, M)`` for a per-mode value.
        valid: ``(B,)`` bool; ``(B, M)`` for a per-mode value.
    """

    value: Tensor
    valid: Tensor


@dataclass
class MetricContext:
    """Inputs of :func:`~ontrack.metrics.compute_metrics`, with the shared terms computed once.

    Attributes are the arguments of :func:`~ontrack.metrics.compute_metrics` (``pred``
    detached); ``config`` holds its margins and thresholds.
    """

    pred: Tensor
    gt: Tensor | None
    prob: Tensor | None
    area: OrientedBoundary | None
    centerlines: Centerlines | None
    start: Tensor | None
    gt_valid: Tensor | None
    mode_valid: Tensor | None
    map_valid: Tensor | None
    config: MetricConfig
    _offroad: OffroadTerms | None = None
    _direction: DirectionTerms | None = None
    _errors: DisplacementErrors | None = None

    def require(self, what: str) -> None:
        """Raise a ValueError naming the input ``what`` when it was not given."""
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
        """The offroad loss's per-point terms (needs ``area``)."""
        if self._offroad is None:
            self.require("area")
            assert self.area is not None
            self._offroad = offroad_terms(
                self.pred, self.area, self.config.margins.offroad_margin, valid=self.point_valid
            )
        return self._offroad

    def direction(self) -> DirectionTerms:
        """The direction loss's per-point terms (needs ``centerlines``)."""
        if self._direction is None:
            self.require("centerlines")
            assert self.centerlines is not None
            self._direction = direction_terms(
                self.pred,
                self.centerlines,
                self.start,
                self.config.margins,
                valid=self.point_valid,
            )
        return self._direction

    def errors(self) -> DisplacementErrors:
        """The displacements of every mode (needs ``gt``)."""
        if self._errors is None:
            self.require("gt")
            assert self.gt is not None
            self._errors = displacement_errors(self.pred, self.gt, self.gt_valid, self.mode_valid)
        return self._errors

    def accuracy(self, fn: Callable[[DisplacementErrors], Tensor]) -> MetricResult:
        """An accuracy metric of the displacements, valid where the sample has a step and mode."""
        errors = self.errors()
        return MetricResult(fn(errors), errors.valid)

    def brier(self) -> MetricResult:
        """brier-minFDE (needs ``gt`` and ``prob``)."""
        self.require("prob")
        assert self.prob is not None
        prob = self.prob
        return self.accuracy(lambda e: brier_of(e, prob))


#: A metric as a function of the shared context.
MetricFunction = Callable[[MetricContext], MetricResult]
