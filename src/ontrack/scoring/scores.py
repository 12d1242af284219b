"""Scoring batches into per-sample rows, and the statistics of those rows for the summary.

One function scores every input: :func:`score_batch` takes a collated batch and predictions in
its agent frame and returns the rows of :data:`~ontrack.formats.evaluation.files.PER_SAMPLE_FILE`
(every metric of :data:`ontrack.metrics.METRICS` by its registry name, the per-mode offroad and
direction values, the keys and the attack variant). Checkpoint evaluations and prediction files
both go through it, so the same predictions give the same numbers whichever way they came.

Scoring runs in float64 (:data:`SCORE_DTYPE`): predictions from elsewhere arrive in world
coordinates and are mapped into the agent frame in float64, and a checkpoint's float32 outputs
are widened before scoring, so both paths see the same values.

Scene-attack variants: a scorer is given a list of :class:`Variant` per batch (the original
batch as ``Variant(NO_ATTACK, 0.0, batch)``, warped copies as other kinds and powers); each
variant's predictions are scored against its own batch and give rows with their
``attack_kind`` / ``attack_power``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import torch
from torch import Tensor

from ontrack.data.batch import AgentBatch
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    AV2_SUBMISSION_COLUMNS,
    KEY_COLUMNS,
    NO_ATTACK,
    NUM_MODES_COLUMN,
    PER_MODE_COLUMNS,
    PROBABILITY_TOLERANCE,
    SAMPLE_ID_COLUMN,
    variant_label,
)
from ontrack.metrics.functional import METRICS, PER_MODE_METRICS, compute_metrics
from ontrack.scoring.stats import bootstrap_mean

__all__ = [
    "METRIC_NAMES",
    "SCORE_DTYPE",
    "MetricOptions",
    "Variant",
    "per_sample_schema",
    "prediction_rows",
    "predictions_schema",
    "score_batch",
    "step_index",
    "summarise_attack",
    "summarise_metrics",
]

#: Every metric of the registry, in registry order: the metric columns of per_sample.parquet.
METRIC_NAMES: tuple[str, ...] = tuple(METRICS)

#: Metrics with per-mode columns (``f"{name}_per_mode"``, :data:`PER_MODE_COLUMNS`).
_PER_MODE = tuple(c.removesuffix("_per_mode") for c in PER_MODE_COLUMNS)
assert all(n in PER_MODE_METRICS for n in _PER_MODE)

#: Floating dtype of all scoring.
SCORE_DTYPE = torch.float64


@dataclass(frozen=True)
class MetricOptions:
    """Margins and thresholds of the metrics (the defaults are the paper's definitions)."""

    offroad_margin: float = 0.5
    distance_margin: float = 2.0
    yaw_margin: float = math.pi / 3
    min_step: float = 0.05
    miss_threshold: float = 2.0
    feasibility_threshold: float = 2.0

    def to_dict(self) -> dict[str, float]:
        """Plain dict of the fields."""
        return asdict(self)


@dataclass(frozen=True)
class Variant:
    """One version of a batch to score: the original scenes or an attacked copy.

    Attributes:
        kind: ``NO_ATTACK`` or the attack's name.
        power: the attack's power (0 for the original).
        batch: the batch to predict on and score against (agent frame).
    """

    kind: str
    power: float
    batch: AgentBatch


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
    idx = step_index(batch.future.shape[1], p.shape[2])
    gt, gt_valid = batch.future.to(SCORE_DTYPE), batch.future_valid
    if idx is not None:
        idx = idx.to(gt.device)
        gt, gt_valid = gt[:, idx], gt_valid[:, idx]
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
        **opts.to_dict(),
    )
    n = batch.batch_size
    extras = batch.extras
    rows: dict[str, Any] = {
        "sample_id": list(batch.sample_id),
        "scenario_id": list(batch.scenario_id),
        "track_id": list(batch.track_id),
        "timestamp": np.fromiter((float(e["timestamp"]) for e in extras), np.float64, n),
        "dataset": [str(e.get("source", "")) for e in extras],
        "attack_kind": [kind] * n,
        "attack_power": np.full(n, float(power), dtype=np.float64),
    }
    # Whole columns at once (numpy / Arrow), not Python floats per sample: row building and
    # the table at the end stay a small fraction of the scoring.
    for name in METRIC_NAMES:
        value, valid = results[name]
        rows[name] = torch.where(valid, value, torch.nan).cpu().numpy().astype(np.float64)
    m_valid = modes.cpu().numpy()
    counts = m_valid.sum(1).astype(np.int64)
    offsets = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(counts, out=offsets[1:])
    for column, name in zip(PER_MODE_COLUMNS, _PER_MODE, strict=True):
        value, valid = results[f"{name}_per_mode"]
        v = torch.where(valid, value, torch.nan).cpu().numpy().astype(np.float64)
        rows[column] = pa.ListArray.from_arrays(pa.array(offsets), pa.array(v[m_valid]))
    rows[NUM_MODES_COLUMN] = counts
    return rows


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
        Column name -> values of :data:`AV2_SUBMISSION_COLUMNS` plus ``sample_id`` (one entry
        per valid mode, sample by sample, modes in order; trajectories as Arrow list arrays).
    """
    world = batch.to_world(pred.detach().to(torch.float64)).cpu().numpy()
    pr = prob.detach().to(torch.float64).cpu().numpy()
    valid = np.ones(pr.shape, dtype=bool) if mode_valid is None else mode_valid.cpu().numpy()
    sample, mode = np.nonzero(valid)  # row-major: samples in order, their modes in order
    steps = world.shape[2]
    offsets = pa.array(np.arange(len(sample) + 1, dtype=np.int32) * steps)
    chosen = world[sample, mode]  # (rows, T, 2)

    def pick(keys: Sequence[str]) -> list[str]:
        return [keys[i] for i in sample.tolist()]

    columns: dict[str, Any] = {
        "scenario_id": pick(batch.scenario_id),
        "track_id": pick(batch.track_id),
        "probability": pr[sample, mode].astype(np.float64),
        "predicted_trajectory_x": pa.ListArray.from_arrays(
            offsets, pa.array(np.ascontiguousarray(chosen[..., 0]).reshape(-1))
        ),
        "predicted_trajectory_y": pa.ListArray.from_arrays(
            offsets, pa.array(np.ascontiguousarray(chosen[..., 1]).reshape(-1))
        ),
        SAMPLE_ID_COLUMN: pick(batch.sample_id),
    }
    assert tuple(columns) == (*AV2_SUBMISSION_COLUMNS, SAMPLE_ID_COLUMN)
    return columns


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
    """The Arrow schema of predictions.parquet."""
    return pa.schema(
        [
            pa.field("scenario_id", pa.string()),
            pa.field("track_id", pa.string()),
            pa.field("probability", pa.float64()),
            pa.field("predicted_trajectory_x", pa.list_(pa.float64())),
            pa.field("predicted_trajectory_y", pa.list_(pa.float64())),
            pa.field(SAMPLE_ID_COLUMN, pa.string()),
        ]
    )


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
        [variant_label(k, p) for k, p in zip(kinds, powers, strict=True)], dtype=object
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


def probabilities_off(prob: Tensor, mode_valid: Tensor | None = None) -> int:
    """How many rows of ``(B, M)`` probabilities do not sum to 1 (within the tolerance)."""
    p = prob.detach().to(torch.float64)
    if mode_valid is not None:
        p = torch.where(mode_valid, p, 0.0)
    return int(((p.sum(1) - 1).abs() > PROBABILITY_TOLERANCE).sum())
