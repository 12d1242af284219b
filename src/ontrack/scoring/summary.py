"""The statistics of scored rows that an evaluation's summary holds.

The bootstrap mean of every metric over the original scenes (:func:`summarise_metrics`) and
the scene-attack object (:func:`summarise_attack`); ``ontrack.evaluate.directory`` turns them
into the typed summary (:mod:`ontrack.formats.evaluation.summary`) with counts, settings and
timing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyarrow as pa

from ontrack._arrow import arrow_numpy
from ontrack.formats.evaluation.files import NO_ATTACK, variant_label
from ontrack.scoring.stats import bootstrap_mean
from ontrack.scoring.tables import METRIC_NAMES

__all__ = [
    "WORST_CASE_METRICS",
    "per_sample_values",
    "summarise_attack",
    "summarise_metrics",
]


def summarise_metrics(per_sample: pa.Table) -> dict[str, dict[str, Any]]:
    """Bootstrap mean and 95% interval of every metric over the rows without attack."""
    kinds = np.asarray(per_sample.column("attack_kind").to_pylist(), dtype=object)
    keep = kinds == NO_ATTACK
    out: dict[str, dict[str, Any]] = {}
    for name in METRIC_NAMES:
        values = np.asarray(arrow_numpy(per_sample.column(name)), np.float64)
        out[name] = bootstrap_mean(values[keep]).to_dict()
    return out


#: Per-(sample, variant) quantities whose worst case over powers summary.json reports (schema):
#: the Scene Attack benchmark's SOR and HOR, scored on each sample's most probable mode.
WORST_CASE_METRICS = {"sor": "top_mode_offroad_point_rate", "hor": "top_mode_offroad_rate"}


def per_sample_values(
    sample_ids: np.ndarray, values: np.ndarray, mask: np.ndarray, reduce: str
) -> dict[Any, float]:
    """sample_id -> the mean (``"mean"``) or max (``"max"``) of its finite values in ``mask``.

    The worst case of a sample over the powers of a kind is ``reduce="max"`` over the rows of
    that kind. Samples with no finite value among the ``mask`` rows are left out (so a
    bootstrap over the result counts samples); the samples keep their first row's order.

    Args:
        sample_ids: ``(R,)`` the rows' sample ids.
        values: ``(R,)`` float values (NaN where not defined).
        mask: ``(R,)`` bool, the rows that count.
        reduce: ``"mean"`` or ``"max"``.

    Raises:
        ValueError: for another ``reduce``.
    """
    if reduce not in ("mean", "max"):
        raise ValueError(f"reduce: expected 'mean' or 'max', got {reduce!r}")
    groups: dict[Any, list[float]] = {}
    for sid, v in zip(sample_ids[mask], values[mask], strict=True):
        if math.isfinite(v):
            groups.setdefault(sid, []).append(float(v))
    fn = np.mean if reduce == "mean" else np.max
    return {sid: float(fn(g)) for sid, g in groups.items()}


def _per_sample_reduce(
    sample_ids: np.ndarray, values: np.ndarray, mask: np.ndarray, reduce: str
) -> np.ndarray:
    """The values of :func:`per_sample_values` as an array, one per sample."""
    reduced = per_sample_values(sample_ids, values, mask, reduce)
    return np.fromiter(reduced.values(), np.float64, len(reduced))


def summarise_attack(per_sample: pa.Table) -> dict[str, Any] | None:
    """The scene-attack object of summary.json (see :mod:`ontrack.formats.evaluation.files`).

    Returns:
        None when ``per_sample`` holds no attacked row.
    """
    kinds = np.asarray(per_sample.column("attack_kind").to_pylist(), dtype=object)
    powers = np.asarray(arrow_numpy(per_sample.column("attack_power")), dtype=np.float64)
    attacked = kinds != NO_ATTACK
    if not attacked.any():
        return None
    sample_ids = np.asarray(per_sample.column("sample_id").to_pylist(), dtype=object)
    labels = np.array(
        [variant_label(k, p) for k, p in zip(kinds, powers, strict=True)], dtype=object
    )
    variants = list(dict.fromkeys(labels[attacked]))
    kind_order = list(dict.fromkeys(kinds[attacked]))
    columns = {
        name: np.asarray(arrow_numpy(per_sample.column(name)), np.float64) for name in METRIC_NAMES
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
