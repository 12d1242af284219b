"""The interval record of evaluation results: a point estimate with its confidence interval.

``summary.json`` stores every metric as :meth:`Interval.to_dict` (see
:mod:`ontrack.formats.evaluation.files`); :meth:`Interval.from_dict` reads one back. The
statistics that compute intervals live in :mod:`ontrack.scoring.stats` (which re-exports this
record); this module needs neither torch nor scipy, so that a reader of the files does not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["DEFAULT_CONFIDENCE", "Interval", "IntervalFormatError"]

#: Two-sided confidence level of every interval unless told otherwise.
DEFAULT_CONFIDENCE = 0.95

#: The numeric fields of :meth:`Interval.to_dict`, in order (``count`` is an integer).
_NUMBERS = ("estimate", "low", "high")


class IntervalFormatError(ValueError):
    """A dict that is not an :meth:`Interval.to_dict` (names the field and what was expected)."""


@dataclass(frozen=True)
class Interval:
    """A point estimate with its two-sided confidence interval.

    Attributes:
        estimate: the statistic on the data itself.
        low: lower end of the interval.
        high: upper end of the interval.
        count: number of values (or pairs) that entered.
        confidence: the interval's confidence level.
    """

    estimate: float
    low: float
    high: float
    count: int
    confidence: float = DEFAULT_CONFIDENCE

    def contains(self, value: float) -> bool:
        """True if ``low <= value <= high``."""
        return self.low <= value <= self.high

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (``estimate``, ``low``, ``high``, ``count``, ``confidence``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, value: Mapping[str, Any]) -> Interval:
        """The interval of a :meth:`to_dict` dict, as read back from JSON.

        JSON has no NaN: ``summary.json`` writes a non-finite ``estimate``, ``low`` or ``high``
        as ``null`` (:func:`ontrack.io.to_jsonable`), which reads back as NaN. A dict without
        ``confidence`` has the default one (:data:`DEFAULT_CONFIDENCE`).

        Raises:
            IntervalFormatError: for a value that is not a mapping, a missing field, a number
                field that is not a number or null, or a ``count`` that is not an integer
                ``>= 0``; the message names the field.
        """
        if not isinstance(value, Mapping):
            raise IntervalFormatError(
                f"interval: expected an object with {[*_NUMBERS, 'count']}, got {value!r:.60}"
            )
        missing = [name for name in (*_NUMBERS, "count") if name not in value]
        if missing:
            raise IntervalFormatError(f"interval: missing fields {missing} (has {sorted(value)})")
        estimate, low, high = (_number(value, name) for name in _NUMBERS)
        count = value["count"]
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise IntervalFormatError(f"interval: count: expected an integer >= 0, got {count!r}")
        confidence = value.get("confidence", DEFAULT_CONFIDENCE)
        if isinstance(confidence, bool) or not isinstance(confidence, int | float):
            raise IntervalFormatError(
                f"interval: confidence: expected a number, got {confidence!r:.60}"
            )
        return cls(estimate, low, high, count, float(confidence))


def _number(value: Mapping[str, Any], name: str) -> float:
    """Field ``name`` as a float (``null``: NaN)."""
    got = value[name]
    if got is None:
        return math.nan
    if isinstance(got, bool) or not isinstance(got, int | float):
        raise IntervalFormatError(f"interval: {name}: expected a number (or null), got {got!r:.60}")
    return float(got)
