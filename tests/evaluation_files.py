"""Hand-made evaluation directories written straight from the schema (no scoring involved)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ontrack.formats.evaluation.files import NO_ATTACK, PER_SAMPLE_FILE, SUMMARY_FILE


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
    summary = {
        "name": name if name is not None else path.name,
        "metrics": {},
        "counts": {"samples": n},
        "settings": dict(settings or {}),
    }
    (path / SUMMARY_FILE).write_text(json.dumps(summary))
    return path
