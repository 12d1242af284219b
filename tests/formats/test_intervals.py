"""The interval record of summary.json: written by to_dict, read back by from_dict."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ontrack.formats.intervals import Interval, IntervalFormatError
from ontrack.io import atomic_write_json
from ontrack.scoring.stats import bootstrap_mean


def test_intervals_read_back_as_summary_json_writes_them(tmp_path: Path) -> None:
    values = np.random.default_rng(0).normal(1.0, 0.3, 50)
    intervals = {
        "spread": bootstrap_mean(values),
        "none": bootstrap_mean(np.full(3, np.nan)),  # NaN estimate: JSON null
        "one": bootstrap_mean(values[:1]),
    }
    path = tmp_path / "summary.json"
    atomic_write_json(path, {name: i.to_dict() for name, i in intervals.items()})
    read = {name: Interval.from_dict(d) for name, d in json.loads(path.read_text()).items()}
    assert read["spread"] == intervals["spread"] and read["one"] == intervals["one"]
    none = read["none"]
    assert math.isnan(none.estimate) and math.isnan(none.low) and none.count == 0


def test_interval_without_confidence_has_the_default() -> None:
    got = Interval.from_dict({"estimate": 1, "low": 0.5, "high": 2.0, "count": 4})
    assert got == Interval(1.0, 0.5, 2.0, 4)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([1, 2], "interval: expected an object"),
        ({"estimate": 1.0, "low": 0.0, "count": 2}, r"missing fields \['high'\]"),
        ({"estimate": "1", "low": 0.0, "high": 2.0, "count": 2}, "estimate: expected a number"),
        ({"estimate": 1.0, "low": True, "high": 2.0, "count": 2}, "low: expected a number"),
        ({"estimate": 1.0, "low": 0.0, "high": 2.0, "count": 2.5}, "count: expected an integer"),
        ({"estimate": 1.0, "low": 0.0, "high": 2.0, "count": -1}, "count: expected an integer"),
        (
            {"estimate": 1.0, "low": 0.0, "high": 2.0, "count": 2, "confidence": "95%"},
            "confidence: expected a number",
        ),
    ],
)
def test_malformed_interval_names_the_field(value: object, message: str) -> None:
    with pytest.raises(IntervalFormatError, match=message):
        Interval.from_dict(value)  # type: ignore[arg-type]
