"""The summary of an evaluation directory, and the writing of its files.

:func:`build_summary` is the ``summary.json`` object (see :mod:`ontrack.formats.evaluation.files`):
the bootstrap mean of every metric over the original scenes (:func:`summarise_metrics`), the
scene-attack object (:func:`summarise_attack`), the counts, settings and timing;
:func:`write_evaluation` writes the directory's files atomically.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ontrack.formats.evaluation.files import (
    ATTACK_SUMMARY_KEY,
    NO_ATTACK,
    PER_SAMPLE_FILE,
    PREDICTIONS_FILE,
    SUMMARY_FILE,
)
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.io import atomic_write_bytes, atomic_write_json
from ontrack.scoring.stats import bootstrap_mean
from ontrack.scoring.tables import METRIC_NAMES

__all__ = [
    "WORST_CASE_METRICS",
    "build_summary",
    "summarise_attack",
    "summarise_metrics",
    "write_evaluation",
]


def summarise_metrics(per_sample: pa.Table) -> dict[str, dict[str, Any]]:
    """Bootstrap mean and 95% interval of every metric over the rows without attack."""
    kinds = np.asarray(per_sample.column("attack_kind").to_pylist(), dtype=object)
    keep = kinds == NO_ATTACK
    out: dict[str, dict[str, Any]] = {}
    for name in METRIC_NAMES:
        values = np.asarray(per_sample.column(name).to_numpy(zero_copy_only=False), np.float64)
        out[name] = bootstrap_mean(values[keep]).to_dict()
    return out


#: Per-(sample, variant) quantities whose worst case over powers summary.json reports (schema).
WORST_CASE_METRICS = {"sor": "offroad_point_rate", "hor": "offroad_mode_rate"}


def _variant_label(kind: str, power: float) -> str:
    return f"{kind}:{power:g}"


def _per_sample_reduce(
    sample_ids: np.ndarray, values: np.ndarray, mask: np.ndarray, reduce: str
) -> np.ndarray:
    """One value per sample: the mean or max of its finite ``values`` among the ``mask`` rows.

    Samples with no finite value are left out (so a bootstrap over the result counts samples).
    """
    groups: dict[Any, list[float]] = {}
    for sid, v in zip(sample_ids[mask], values[mask], strict=True):
        if math.isfinite(v):
            groups.setdefault(sid, []).append(float(v))
    fn = np.mean if reduce == "mean" else np.max
    return np.array([fn(g) for g in groups.values()], dtype=np.float64)


def summarise_attack(per_sample: pa.Table) -> dict[str, Any] | None:
    """The scene-attack object of summary.json (see :mod:`ontrack.formats.evaluation.files`).

    Returns:
        None when ``per_sample`` holds no attacked row.
    """
    kinds = np.asarray(per_sample.column("attack_kind").to_pylist(), dtype=object)
    powers = np.asarray(per_sample.column("attack_power").to_numpy(), dtype=np.float64)
    attacked = kinds != NO_ATTACK
    if not attacked.any():
        return None
    sample_ids = np.asarray(per_sample.column("sample_id").to_pylist(), dtype=object)
    labels = np.array(
        [_variant_label(k, p) for k, p in zip(kinds, powers, strict=True)], dtype=object
    )
    variants = list(dict.fromkeys(labels[attacked]))
    kind_order = list(dict.fromkeys(kinds[attacked]))
    columns = {
        name: np.asarray(per_sample.column(name).to_numpy(zero_copy_only=False), np.float64)
        for name in METRIC_NAMES
    }

    def block(mask: np.ndarray, per_variant: bool) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, values in columns.items():
            if per_variant:
                v = values[mask]
            else:
                v = _per_sample_reduce(sample_ids, values, mask, "mean")
            out[name] = bootstrap_mean(v).to_dict()
        return out

    worst: dict[str, Any] = {}
    for key, name in WORST_CASE_METRICS.items():
        values = columns[name]
        worst[key] = {
            "metric": name,
            "all": bootstrap_mean(
                _per_sample_reduce(sample_ids, values, attacked, "max")
            ).to_dict(),
            "per_kind": {
                k: bootstrap_mean(
                    _per_sample_reduce(sample_ids, values, attacked & (kinds == k), "max")
                ).to_dict()
                for k in kind_order
            },
        }
    return {
        "variants": variants,
        "metrics": {
            "overall": block(attacked, per_variant=False),
            "per_kind": {k: block(attacked & (kinds == k), per_variant=False) for k in kind_order},
            "per_variant": {v: block(labels == v, per_variant=True) for v in variants},
        },
        "worst_case": worst,
        "counts": {"variants": len(variants), "attacked_rows": int(attacked.sum())},
    }


def write_evaluation(
    out: str | os.PathLike[str],
    per_sample: pa.Table,
    summary: Mapping[str, Any],
    predictions: pa.Table | None = None,
) -> None:
    """Write an evaluation directory's files atomically (the directory must exist).

    ``predictions`` (:data:`PREDICTIONS_FILE`) is written by :class:`Av2Submission`.
    """
    d = Path(out)
    if predictions is not None:
        Av2Submission(predictions).to_file(d / PREDICTIONS_FILE)
    atomic_write_bytes(d / PER_SAMPLE_FILE, lambda f: pq.write_table(per_sample, f))
    atomic_write_json(d / SUMMARY_FILE, summary)


def _version() -> str:
    from ontrack import __version__

    return str(__version__)


def build_summary(
    name: str,
    per_sample: Any,
    counts: Mapping[str, Any],
    settings: Mapping[str, Any],
    started: float,
    problems: list[str] | None = None,
) -> dict[str, Any]:
    """The summary.json object of an evaluation (see :mod:`ontrack.formats.evaluation.files`).

    ``started`` is :func:`time.perf_counter` when the evaluation began: ``timing`` covers
    everything up to the finished summary (loading, prediction, scoring, the intervals), not
    the writing of the files.
    """
    scored = int(counts.get("predictions_matched", 0))
    metrics = summarise_metrics(per_sample)
    attack = summarise_attack(per_sample)
    seconds = time.perf_counter() - started
    summary: dict[str, Any] = {
        "name": name,
        "metrics": metrics,
        "counts": {"speed_corrected": 0, **counts},
        "settings": {
            "attack": None,
            "speed_correction": False,
            **settings,
            "ontrack_version": _version(),
        },
        "timing": {
            "seconds": seconds,
            "samples_per_second": scored / seconds if seconds > 0 else None,
        },
        "problems": list(problems or []),
    }
    if attack is not None:
        attack["counts"]["speed_corrected"] = int(summary["counts"]["speed_corrected"])
        summary[ATTACK_SUMMARY_KEY] = attack
    return summary
