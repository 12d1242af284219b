"""``ontrack bench evaluation``: both loops over the same samples, paired ratios printed."""

from __future__ import annotations

from pathlib import Path

import pytest

from ontrack.bench.evaluation import main, measure


def test_both_loops_score_every_sample(checkpoint: Path) -> None:
    r = measure(str(checkpoint), "synthetic:40:5", batch_size=16, repeats=2)
    n = r["samples"]
    assert n > 32  # the warm-up (two batches) does not cover the whole pass
    assert len(r["evaluate_runs"]) == len(r["validate_runs"]) == 2
    ratios = [v / e for e, v in zip(r["evaluate_runs"], r["validate_runs"], strict=True)]
    assert r["evaluate_over_validate"]["min"] == pytest.approx(min(ratios))
    assert r["evaluate_over_validate"]["max"] == pytest.approx(max(ratios))
    for key in ("evaluate_samples_per_second", "validate_samples_per_second"):
        spread = r[key]
        assert 0 < spread["min"] <= spread["median"] <= spread["max"]
    assert r["whole_evaluate_samples_per_second"] == pytest.approx(n / r["whole_evaluate_seconds"])


def test_prints_the_paired_ratio(checkpoint: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(checkpoint), "--data", "synthetic:2:5", "--batch-size", "16",
                 "--repeats", "1"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "evaluate / validate:" in out and "over 1 paired repeats" in out
    assert "ontrack evaluate as a whole" in out
