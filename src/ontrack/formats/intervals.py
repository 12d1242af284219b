"""The interval record of result files: a point estimate with its confidence interval.

Only the record (no statistics, no scipy): :mod:`ontrack.scoring.stats` computes intervals;
``summary.json`` stores them in the form of :meth:`Interval.to_dict`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["Interval"]


@dataclass(frozen=True)
class Interval:
    """A point estimate with its two-sided confidence interval.

    Attributes:
        estimate: the statistic on the data itself (NaN without any value).
        low: lower end of the interval.
        high: upper end of the interval.
        count: number of values (or pairs) that entered.
        confidence: the interval's confidence level.
    """

    estimate: float
    low: float
    high: float
    count: int
    confidence: float = 0.95

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (``estimate``, ``low``, ``high``, ``count``, ``confidence``)."""
        return asdict(self)
