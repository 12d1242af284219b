"""Confidence intervals for evaluation results: bootstrap over samples, and across seeds.

Every comparison this project reports is *paired*: two evaluations of the same samples are
resampled together, so the interval of a change reflects the per-sample differences, not the
spread of two independent means. Intervals are percentile bootstrap intervals computed with
:func:`scipy.stats.bootstrap` (``method="percentile"``, deterministic for a given ``seed``);
across training seeds the Student-t interval of the mean is used.

Values that are NaN (a metric not defined for a sample, e.g. the direction metric of a scene
without centrelines) are left out; with ``paired`` statistics a pair is kept only where both
values are finite. Fewer than two usable values give an interval equal to the estimate (or NaN
with no value at all); ``count`` always says how many values entered.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

# Re-exported: the record lives with the file formats (summary.json stores it), below scoring.
from ontrack.formats.intervals import DEFAULT_CONFIDENCE, Interval

__all__ = [
    "DEFAULT_CONFIDENCE",
    "DEFAULT_RESAMPLES",
    "Interval",
    "bootstrap_mean",
    "paired_change",
    "seed_interval",
]

#: Bootstrap resamples unless told otherwise.
DEFAULT_RESAMPLES = 2000


def _finite(values: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of per-sample values, got shape {a.shape}")
    return a


def _degenerate(estimate: float, count: int, confidence: float) -> Interval:
    return Interval(estimate, estimate, estimate, count, confidence)


def bootstrap_mean(
    values: ArrayLike,
    *,
    confidence: float = DEFAULT_CONFIDENCE,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
) -> Interval:
    """Mean of per-sample values with a percentile bootstrap interval.

    Args:
        values: ``(N,)`` per-sample values; NaN entries are ignored.
        confidence: two-sided level in (0, 1).
        resamples: bootstrap resamples.
        seed: seed of the resampling (same seed, same interval).

    Returns:
        The interval of the mean over the finite values.
    """
    a = _finite(values, "values")
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return _degenerate(math.nan, 0, confidence)
    mean = float(a.mean())
    if len(a) < 2 or np.all(a == a[0]):
        return _degenerate(mean, len(a), confidence)
    res = stats.bootstrap(
        (a,),
        np.mean,
        confidence_level=confidence,
        n_resamples=resamples,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return Interval(mean, float(ci.low), float(ci.high), len(a), confidence)


def paired_change(
    baseline: ArrayLike,
    candidate: ArrayLike,
    *,
    relative: bool = True,
    confidence: float = DEFAULT_CONFIDENCE,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
) -> Interval:
    """Change of the mean from ``baseline`` to ``candidate`` over the same samples.

    The two arrays are aligned by position (sample ``i`` of one is sample ``i`` of the other)
    and resampled together.

    Args:
        baseline: ``(N,)`` per-sample values of the reference.
        candidate: ``(N,)`` per-sample values of the compared model, same samples.
        relative: report ``100 (mean(candidate) - mean(baseline)) / mean(baseline)`` (percent);
            otherwise the plain difference of the means.
        confidence: two-sided level in (0, 1).
        resamples: bootstrap resamples.
        seed: seed of the resampling.

    Returns:
        The interval of the change; NaN estimate when no pair is finite, or when ``relative``
        and the baseline mean is 0.

    Raises:
        ValueError: if the arrays differ in length.
    """
    b = _finite(baseline, "baseline")
    c = _finite(candidate, "candidate")
    if b.shape != c.shape:
        raise ValueError(
            f"candidate: expected the same {len(b)} samples as baseline, got {len(c)} values"
        )
    keep = np.isfinite(b) & np.isfinite(c)
    b, c = b[keep], c[keep]
    n = len(b)
    if n == 0:
        return _degenerate(math.nan, 0, confidence)

    def change(x: NDArray[np.float64], y: NDArray[np.float64], axis: int = -1) -> Any:
        mb, mc = x.mean(axis=axis), y.mean(axis=axis)
        if not relative:
            return mc - mb
        with np.errstate(divide="ignore", invalid="ignore"):
            return 100.0 * (mc - mb) / mb

    estimate = float(change(b, c))
    if not math.isfinite(estimate):
        return _degenerate(math.nan, n, confidence)
    if n < 2 or np.array_equal(b, c):
        return _degenerate(estimate, n, confidence)
    res = stats.bootstrap(
        (b, c),
        change,
        paired=True,
        vectorized=True,
        confidence_level=confidence,
        n_resamples=resamples,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    low, high = float(ci.low), float(ci.high)
    if not (math.isfinite(low) and math.isfinite(high)):
        # Resamples whose baseline mean is 0 give an unbounded relative change.
        low, high = -math.inf, math.inf
    return Interval(estimate, low, high, n, confidence)


def seed_interval(values: Sequence[float], *, confidence: float = DEFAULT_CONFIDENCE) -> Interval:
    """Mean across training seeds with the Student-t interval of the mean.

    Args:
        values: one value per seed (e.g. each seed's mean minADE); NaN entries are ignored.
        confidence: two-sided level in (0, 1).
    """
    a = _finite(list(values), "values")
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return _degenerate(math.nan, 0, confidence)
    mean = float(a.mean())
    if len(a) < 2:
        return _degenerate(mean, len(a), confidence)
    half = float(stats.t.ppf(0.5 + confidence / 2, len(a) - 1)) * float(
        a.std(ddof=1) / math.sqrt(len(a))
    )
    return Interval(mean, mean - half, mean + half, len(a), confidence)
