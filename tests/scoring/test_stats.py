"""Bootstrap and seed intervals: coverage on known distributions, pairing, degenerate input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ontrack.scoring.stats import bootstrap_mean, paired_change, seed_interval


def test_bootstrap_mean_coverage_on_known_distribution() -> None:
    # Exponential(1) samples of size 60: the true mean is 1; a 95% interval must cover it in
    # roughly 95% of repetitions (percentile intervals under-cover slightly for skewed data).
    rng = np.random.default_rng(1)
    hits = 0
    repeats = 200
    for k in range(repeats):
        values = rng.exponential(1.0, size=60)
        hits += bootstrap_mean(values, resamples=500, seed=k).contains(1.0)
    assert 0.88 <= hits / repeats <= 0.99


def test_paired_change_coverage_of_known_relative_change() -> None:
    # candidate = 0.8 * baseline + small noise: the true relative change of the means is -20%.
    rng = np.random.default_rng(2)
    hits = 0
    repeats = 150
    for k in range(repeats):
        base = rng.gamma(2.0, 1.0, size=80)
        cand = 0.8 * base + rng.normal(0.0, 0.1, size=80)
        hits += paired_change(base, cand, resamples=500, seed=k).contains(-20.0)
    assert 0.88 <= hits / repeats <= 1.0


def test_pairing_narrows_the_interval() -> None:
    rng = np.random.default_rng(3)
    base = rng.gamma(2.0, 1.0, size=200)
    cand = base * 0.95
    paired = paired_change(base, cand)
    assert paired.estimate == pytest.approx(-5.0)
    assert paired.high - paired.low < 1e-9  # every resample sees the same -5 % change
    shuffled = paired_change(base, rng.permutation(cand))
    assert shuffled.high - shuffled.low > 5.0


def test_model_against_itself_is_zero_change() -> None:
    values = np.random.default_rng(4).normal(3.0, 1.0, size=50)
    same = paired_change(values, values.copy())
    assert same.estimate == 0.0 and same.contains(0.0)
    assert paired_change(values, values, relative=False).contains(0.0)


def test_nan_values_are_left_out() -> None:
    values = np.array([1.0, np.nan, 3.0, 5.0])
    iv = bootstrap_mean(values)
    assert iv.estimate == pytest.approx(3.0) and iv.count == 3
    pair = paired_change(np.array([1.0, 2.0, np.nan]), np.array([2.0, np.nan, 1.0]))
    assert pair.count == 1 and pair.estimate == pytest.approx(100.0)


def test_degenerate_inputs() -> None:
    assert math.isnan(bootstrap_mean(np.array([np.nan])).estimate)
    one = bootstrap_mean(np.array([2.5]))
    assert (one.estimate, one.low, one.high, one.count) == (2.5, 2.5, 2.5, 1)
    zero_base = paired_change(np.zeros(5), np.ones(5))
    assert math.isnan(zero_base.estimate)
    with pytest.raises(ValueError, match="candidate: expected the same 3 samples"):
        paired_change(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="values: expected a 1-D array"):
        bootstrap_mean(np.ones((2, 2)))


def test_seed_interval_matches_student_t() -> None:
    iv = seed_interval([1.0, 2.0, 3.0])
    # mean 2, sd 1, n 3: half width t_{0.975, 2} / sqrt(3) = 4.3027 / 1.7321
    assert iv.estimate == pytest.approx(2.0)
    assert iv.high - 2.0 == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)
    assert seed_interval([4.0]).low == 4.0
