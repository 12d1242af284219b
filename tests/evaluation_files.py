"""Hand-made evaluation directories written straight from the schema (no scoring involved)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ontrack.formats.evaluation.files import NO_ATTACK, PER_SAMPLE_FILE, SUMMARY_FILE
from ontrack.formats.evaluation.summary import Summary

#: The settings of a hand-made evaluation (no source, checkpoint or file behind it).
HAND_MADE_SETTINGS: dict[str, Any] = {
    "data": "hand-made",
    "checkpoint": None,
    "predictions": None,
    "predictions_format": None,
    "prediction_steps": 60,
    "sample_config": {},
    "run_config": None,
    "model": None,
    "batch_size": 64,
    "device": "cpu",
    "devices": 1,
    "limit": None,
    "strict": False,
    "metric_options": {},
    "attack": None,
    "speed_correction": False,
    "split": {"side": "all"},
    "ontrack_version": "0.0.0",
}


def hand_made_summary(name: str, rows: int, settings: Mapping[str, Any] | None = None) -> Summary:
    """A complete summary without metrics (reports compute theirs from the rows)."""
    nothing: dict[str, int] = {}
    counts = {
        "samples": rows,
        "predictions": rows,
        "prediction_rows": rows,
        "predictions_matched": rows,
        "rows": rows,
        "samples_without_prediction": nothing,
        "predictions_without_sample": nothing,
        "malformed": nothing,
        "normalised_probabilities": 0,
        "mode_counts": nothing,
        "skipped": nothing,
        "listing_skipped": [],
        "map_undefined": nothing,
        "speed_corrected": 0,
        "not_in_split": nothing,
    }
    return Summary.from_dict(
        {
            "name": name,
            "metrics": {},
            "counts": counts,
            "settings": {**HAND_MADE_SETTINGS, **(settings or {})},
            "timing": {"seconds": 0.0, "samples_per_second": None},
            "problems": [],
        }
    )


def write_evaluation(
    path: Path,
    sample_ids: Sequence[str],
    metrics: Mapping[str, Sequence[float]],
    *,
    name: str | None = None,
    attack_kind: Sequence[str] | None = None,
    attack_power: Sequence[float] | None = None,
    settings: Mapping[str, Any] | None = None,
    extra_columns: Mapping[str, pa.Array] | None = None,
    drop: Sequence[str] = (),
) -> Path:
    """Write ``per_sample.parquet`` and ``summary.json`` of one evaluation; returns ``path``."""
    path.mkdir(parents=True, exist_ok=True)
    n = len(sample_ids)
    kinds = list(attack_kind) if attack_kind is not None else [NO_ATTACK] * n
    powers = list(attack_power) if attack_power is not None else [0.0] * n
    columns: dict[str, Any] = {
        "sample_id": pa.array(list(sample_ids), pa.string()),
        "scenario_id": pa.array([s.split("/")[0] for s in sample_ids], pa.string()),
        "track_id": pa.array(["7"] * n, pa.string()),
        "timestamp": pa.array([1.9] * n, pa.float64()),
        "dataset": pa.array(["synthetic"] * n, pa.string()),
        "attack_kind": pa.array(kinds, pa.string()),
        "attack_power": pa.array(powers, pa.float64()),
    }
    for metric, values in metrics.items():
        columns[metric] = pa.array(np.asarray(values, np.float64), pa.float64())
    columns["num_modes"] = pa.array([6] * n, pa.int64())
    columns["offroad_per_mode"] = pa.array([[0.0] * 6] * n, pa.list_(pa.float64()))
    columns["direction_per_mode"] = pa.array([[0.0] * 6] * n, pa.list_(pa.float64()))
    for key, col in (extra_columns or {}).items():
        columns[key] = col
    for key in drop:
        columns.pop(key)
    pq.write_table(pa.table(columns), path / PER_SAMPLE_FILE)
    hand_made_summary(name if name is not None else path.name, n, settings).write(
        path / SUMMARY_FILE
    )
    return path
