"""Scoring batches into per-sample rows, and the files of an evaluation directory.

One function scores every input: :func:`score_batch` takes a collated batch and predictions in
its agent frame and returns the rows of :data:`~ontrack.formats.evaluation.files.PER_SAMPLE_FILE`
(every metric of :data:`ontrack.metrics.METRICS` by its registry name, the per-mode offroad and
direction values, the keys and the attack variant). Checkpoint evaluations and prediction files
both go through it, so the same predictions give the same numbers whichever way they came.

Scoring runs in float64 (:data:`SCORE_DTYPE`): predictions from elsewhere arrive in world
coordinates and are mapped into the agent frame in float64, and a checkpoint's float32 outputs
are widened before scoring, so both paths see the same values.

Scene-attack variants: a scorer is given a list of :data:`Variant` per batch (the original
batch as ``Variant(NO_ATTACK, 0.0, batch)``, warped copies as :func:`ontrack.attack.attack_batch`
yields them: :data:`Variant` is :class:`ontrack.attack.AttackedBatch`); each variant's
predictions are scored against its own batch (:func:`score_variant`) and give rows with their
``attack_kind`` / ``attack_power``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch import Tensor

from ontrack.attack import AttackedBatch
from ontrack.data.batch import AgentBatch
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    ATTACK_SUMMARY_KEY,
    KEY_COLUMNS,
    NO_ATTACK,
    NUM_MODES_COLUMN,
    PER_MODE_COLUMNS,
    PER_SAMPLE_FILE,
    PREDICTIONS_FILE,
    SAMPLE_ID_COLUMN,
    SUMMARY_FILE,
)
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.io import atomic_write_bytes, atomic_write_json
from ontrack.losses.config import MapLossConfig
from ontrack.metrics.functional import METRICS, PER_MODE_METRICS, MetricResult, compute_metrics
from ontrack.scoring.stats import bootstrap_mean

__all__ = [
    "DEFAULT_MISS_THRESHOLD_M",
    "METRIC_NAMES",
    "SCORE_DTYPE",
    "MetricOptions",
    "Variant",
    "build_summary",
    "per_sample_schema",
    "prediction_rows",
    "predictions_schema",
    "score_batch",
    "score_variant",
    "step_index",
    "summarise_attack",
    "summarise_metrics",
    "write_evaluation",
]

#: Every metric of the registry, in registry order: the metric columns of per_sample.parquet.
METRIC_NAMES: tuple[str, ...] = tuple(METRICS)

#: Metrics with per-mode columns (``f"{name}_per_mode"``, :data:`PER_MODE_COLUMNS`).
_PER_MODE = tuple(c.removesuffix("_per_mode") for c in PER_MODE_COLUMNS)
assert all(n in PER_MODE_METRICS for n in _PER_MODE)

#: Floating dtype of all scoring.
SCORE_DTYPE = torch.float64


#: Miss threshold of the miss rates, metres (the paper's and the benchmarks' 2 m). Held here
#: until :mod:`ontrack.metrics` gives its default as a constant.
DEFAULT_MISS_THRESHOLD_M = 2.0


@dataclass(frozen=True)
class MetricOptions:
    """Margins and thresholds of the metrics (the defaults are the paper's definitions).

    Attributes:
        map_losses: the margins of the map metrics, the same object as the training
            objective's (:class:`~ontrack.losses.config.MapLossConfig`, validated there).
        miss_threshold_m: distance, metres, beyond which a final (or any) point is a miss.

    Raises:
        ValueError: for a miss threshold that is not a finite number > 0.
    """

    map_losses: MapLossConfig = field(default_factory=MapLossConfig)
    miss_threshold_m: float = DEFAULT_MISS_THRESHOLD_M

    def __post_init__(self) -> None:
        value = self.miss_threshold_m
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if not (number and math.isfinite(value) and value > 0):
            raise ValueError(f"miss_threshold_m: expected a finite number > 0, got {value!r}")

    def metric_arguments(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~ontrack.metrics.compute_metrics` for these options.

        The metrics take their margins as keyword arguments (no config object yet): the map
        margins as :meth:`MapLossConfig.metric_options` gives them, and ``miss_threshold``.
        """
        return {**self.map_losses.metric_options(), "miss_threshold": self.miss_threshold_m}

    def to_dict(self) -> dict[str, float]:
        """The flat dict of ``summary["settings"]["metric_options"]``.

        The margins of :attr:`map_losses` by their names and ``miss_threshold`` (metres), in
        the order summary.json has always had them (``miss_threshold`` before
        ``feasibility_threshold``).
        """
        margins = self.map_losses.metric_options()
        feasibility = margins.pop("feasibility_threshold")
        return {
            **margins,
            "miss_threshold": self.miss_threshold_m,
            "feasibility_threshold": feasibility,
        }


#: One version of a batch to score, ``(kind, power, batch)``: the original scenes as
#: ``Variant(NO_ATTACK, 0.0, batch)``, an attacked copy as :func:`ontrack.attack.attack_batch`
#: yields it (the same type, so its copies are scored as they come; see :func:`score_variant`).
Variant = AttackedBatch


def step_index(horizon: int, steps: int) -> Tensor | None:
    """Ground-truth steps that ``steps`` points over a ``horizon``-step future correspond to.

    Returns None when ``steps == horizon``, else ``(steps,)`` indices ``(k + 1) * r - 1`` with
    ``r = horizon // steps`` (e.g. 12 points at 2 Hz over 60 steps at 10 Hz: 4, 9, ..., 59).

    Raises:
        ValueError: if ``steps`` does not divide ``horizon``.
    """
    if steps == horizon:
        return None
    if steps < 1 or horizon % steps:
        raise ValueError(
            f"trajectory length: expected {horizon} points or a divisor of it, got {steps}"
        )
    r = horizon // steps
    return torch.arange(1, steps + 1) * r - 1


def _ground_truth(batch: AgentBatch, steps: int) -> tuple[Tensor, Tensor]:
    """What ``steps`` predicted points are compared with: ground truth and its validity.

    Returns:
        ``(B, steps, 2)`` ground truth in :data:`SCORE_DTYPE` and ``(B, steps)`` validity, at
        the steps of :func:`step_index`.
    """
    gt, gt_valid = batch.future.to(SCORE_DTYPE), batch.future_valid
    idx = step_index(batch.future.shape[1], steps)
    if idx is not None:
        idx = idx.to(gt.device)
        gt, gt_valid = gt[:, idx], gt_valid[:, idx]
    return gt, gt_valid


def _key_columns(batch: AgentBatch, kind: str, power: float) -> dict[str, Any]:
    """The key and attack columns of the batch's rows."""
    n = batch.batch_size
    extras = batch.extras
    return {
        "sample_id": list(batch.sample_id),
        "scenario_id": list(batch.scenario_id),
        "track_id": list(batch.track_id),
        "timestamp": np.fromiter((float(e["timestamp"]) for e in extras), np.float64, n),
        "dataset": [str(e.get("source", "")) for e in extras],
        "attack_kind": [kind] * n,
        "attack_power": np.full(n, float(power), dtype=np.float64),
    }


def _metric_columns(results: Mapping[str, MetricResult], modes: Tensor) -> dict[str, Any]:
    """Every metric (NaN where not valid), the per-mode lists and the mode count.

    Whole columns at once (numpy / Arrow), not Python floats per sample: row building and the
    table at the end stay a small fraction of the scoring.

    Args:
        results: :func:`~ontrack.metrics.compute_metrics` of :data:`METRIC_NAMES` with the
            per-mode values of :data:`_PER_MODE`.
        modes: ``(B, M)`` modes that exist; a per-mode list holds the valid modes only.
    """
    columns: dict[str, Any] = {}
    for name in METRIC_NAMES:
        value, valid = results[name]
        columns[name] = torch.where(valid, value, torch.nan).cpu().numpy().astype(np.float64)
    m_valid = modes.cpu().numpy()
    counts = m_valid.sum(1).astype(np.int64)
    offsets = np.zeros(len(counts) + 1, dtype=np.int32)
    np.cumsum(counts, out=offsets[1:])
    for column, name in zip(PER_MODE_COLUMNS, _PER_MODE, strict=True):
        value, valid = results[f"{name}_per_mode"]
        v = torch.where(valid, value, torch.nan).cpu().numpy().astype(np.float64)
        columns[column] = pa.ListArray.from_arrays(pa.array(offsets), pa.array(v[m_valid]))
    columns[NUM_MODES_COLUMN] = counts
    return columns


def score_batch(
    batch: AgentBatch,
    pred: Tensor,
    prob: Tensor,
    mode_valid: Tensor | None = None,
    *,
    kind: str = NO_ATTACK,
    power: float = 0.0,
    options: MetricOptions | None = None,
) -> dict[str, list[Any]]:
    """Score predictions of one batch into per-sample rows.

    Args:
        batch: the samples (any dtype; scored in :data:`SCORE_DTYPE`).
        pred: ``(B, M, T, 2)`` predictions in the batch's agent frame; ``T`` is the batch's
            future length or a divisor of it (see :func:`step_index`).
        prob: ``(B, M)`` mode probabilities (used as given).
        mode_valid: ``(B, M)`` modes that exist (samples with fewer modes are padded); all
            when None.
        kind: ``attack_kind`` of the rows.
        power: ``attack_power`` of the rows.
        options: metric margins and thresholds.

    Returns:
        Column name -> ``B`` values (a list, a numpy array or an Arrow array; for
        :func:`rows_table`): the key columns, the attack columns, one value per metric (NaN
        where not defined), the per-mode lists (an Arrow list array: valid modes only, NaN
        where the metric does not score a mode) and the mode count.
    """
    opts = options or MetricOptions()
    # Only what the metrics read goes to SCORE_DTYPE (not the model inputs: agents, polylines).
    p = pred.detach().to(device=batch.future.device, dtype=SCORE_DTYPE)
    gt, gt_valid = _ground_truth(batch, p.shape[2])
    modes = (
        torch.ones(p.shape[:2], dtype=torch.bool, device=p.device)
        if mode_valid is None
        else mode_valid.to(p.device)
    )
    every_mode = bool(modes.all())  # no mask then: the kernels' unmasked path
    results = compute_metrics(
        METRIC_NAMES,
        p,
        gt=gt,
        prob=prob.detach().to(p.device, SCORE_DTYPE),
        area=batch.area.to(dtype=SCORE_DTYPE),
        centerlines=batch.centerlines.to(dtype=SCORE_DTYPE),
        start=batch.start.to(SCORE_DTYPE),
        gt_valid=gt_valid,
        mode_valid=None if every_mode else modes,
        map_valid=batch.map_target_mask(),
        per_mode=_PER_MODE,
        **opts.metric_arguments(),
    )
    return {**_key_columns(batch, kind, power), **_metric_columns(results, modes)}


def score_variant(
    variant: Variant,
    pred: Tensor,
    prob: Tensor,
    mode_valid: Tensor | None = None,
    *,
    options: MetricOptions | None = None,
) -> dict[str, list[Any]]:
    """:func:`score_batch` of predictions on one variant, against its own batch.

    The rows carry the variant's ``attack_kind`` and ``attack_power``.
    """
    return score_batch(
        variant.batch,
        pred,
        prob,
        mode_valid,
        kind=variant.kind,
        power=variant.power,
        options=options,
    )


def prediction_rows(
    batch: AgentBatch, pred: Tensor, prob: Tensor, mode_valid: Tensor | None = None
) -> dict[str, Any]:
    """Predictions in the Argoverse 2 submission schema (world frame, one row per mode).

    Args:
        batch: the samples the predictions are for.
        pred: ``(B, M, T, 2)`` agent-frame predictions.
        prob: ``(B, M)`` probabilities.
        mode_valid: ``(B, M)`` modes that exist; all when None.

    Returns:
        :meth:`Av2Submission.columns <ontrack.formats.predictions.av2.Av2Submission.columns>`
        of the predictions: one entry per valid mode, sample by sample, modes in order.
    """
    world = batch.to_world(pred.detach().to(torch.float64)).cpu().numpy()
    pr = prob.detach().to(torch.float64).cpu().numpy()
    valid = np.ones(pr.shape, dtype=bool) if mode_valid is None else mode_valid.cpu().numpy()
    keys = {
        "scenario_id": batch.scenario_id,
        "track_id": batch.track_id,
        SAMPLE_ID_COLUMN: batch.sample_id,
    }
    return Av2Submission.columns(world, pr, valid, keys)


def per_sample_schema() -> pa.Schema:
    """The Arrow schema of per_sample.parquet."""
    fields: list[pa.Field] = [
        pa.field("sample_id", pa.string()),
        pa.field("scenario_id", pa.string()),
        pa.field("track_id", pa.string()),
        pa.field("timestamp", pa.float64()),
        pa.field("dataset", pa.string()),
        pa.field("attack_kind", pa.string()),
        pa.field("attack_power", pa.float64()),
    ]
    assert [f.name for f in fields] == [*KEY_COLUMNS, *ATTACK_COLUMNS]
    fields += [pa.field(name, pa.float64()) for name in METRIC_NAMES]
    fields += [pa.field(c, pa.list_(pa.float64())) for c in PER_MODE_COLUMNS]
    fields.append(pa.field(NUM_MODES_COLUMN, pa.int64()))
    return pa.schema(fields)


def predictions_schema() -> pa.Schema:
    """The Arrow schema of predictions.parquet (:meth:`Av2Submission.schema`)."""
    return Av2Submission.schema()


def rows_table(rows: Sequence[Mapping[str, Any]], schema: pa.Schema) -> pa.Table:
    """Concatenate row dicts (as returned by :func:`score_batch`) into a table of ``schema``.

    A column of a part may be a list, a numpy array or an Arrow array; each part becomes one
    chunk of the table's columns (no copy through Python objects).
    """
    columns = {
        f.name: pa.chunked_array([_as_arrow(part[f.name], f.type) for part in rows], f.type)
        for f in schema
    }
    return pa.table(columns, schema=schema)


def _as_arrow(values: Any, type: pa.DataType) -> pa.Array:
    if isinstance(values, pa.Array):
        return values if values.type == type else values.cast(type)
    return pa.array(values, type=type)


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
