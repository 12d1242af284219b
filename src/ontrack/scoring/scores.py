"""Scoring batches into per-sample rows.

One function scores every input: :func:`score_batch` takes a collated batch and predictions in
its agent frame and returns the rows of :data:`~ontrack.formats.evaluation.files.PER_SAMPLE_FILE`
(every metric of :data:`ontrack.metrics.METRICS` by its registry name, the per-mode offroad and
direction values, the keys and the attack variant). Checkpoint evaluations and prediction files
both go through it, so the same predictions give the same numbers whichever way they came. The
rows become tables in :mod:`ontrack.scoring.tables`; the summary and the files of an evaluation
directory are :mod:`ontrack.scoring.summary`.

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

from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa
import torch
from torch import Tensor

from ontrack.attack import AttackedBatch
from ontrack.data.batch import AgentBatch
from ontrack.formats.evaluation.files import (
    ATTACK_SPEED_SCALE_COLUMN,
    NO_ATTACK,
    NUM_MODES_COLUMN,
    PER_MODE_COLUMNS,
    SAMPLE_ID_COLUMN,
)
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.metrics import MetricConfig
from ontrack.metrics.functional import MetricResult, compute_metrics

# Re-exported for the importers of this module (evaluate/): the tables and the summary have
# their own modules.
from ontrack.scoring.summary import summarise_attack, summarise_metrics
from ontrack.scoring.tables import (
    METRIC_NAMES,
    PER_MODE_METRICS_SCORED,
    per_sample_schema,
    predictions_schema,
    rows_table,
)

__all__ = [
    "METRIC_NAMES",
    "SCORE_DTYPE",
    "Variant",
    "per_sample_schema",
    "prediction_rows",
    "predictions_schema",
    "rows_table",
    "score_batch",
    "score_variant",
    "step_index",
    "summarise_attack",
    "summarise_metrics",
]

#: Floating dtype of all scoring.
SCORE_DTYPE = torch.float64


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
        ATTACK_SPEED_SCALE_COLUMN: np.fromiter(
            (float(e.get(ATTACK_SPEED_SCALE_COLUMN, 1.0)) for e in extras), np.float64, n
        ),
    }


def _metric_columns(results: Mapping[str, MetricResult], modes: Tensor) -> dict[str, Any]:
    """Every metric (NaN where not valid), the per-mode lists and the mode count.

    Whole columns at once (numpy / Arrow), not Python floats per sample: row building and the
    table at the end stay a small fraction of the scoring.

    Args:
        results: :func:`~ontrack.metrics.compute_metrics` of :data:`METRIC_NAMES` with the
            per-mode values of :data:`~ontrack.scoring.tables.PER_MODE_METRICS_SCORED`.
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
    for column, name in zip(PER_MODE_COLUMNS, PER_MODE_METRICS_SCORED, strict=True):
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
    options: MetricConfig | None = None,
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
    opts = options or MetricConfig()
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
        per_mode=PER_MODE_METRICS_SCORED,
        **opts.options(),
    )
    return {**_key_columns(batch, kind, power), **_metric_columns(results, modes)}


def score_variant(
    variant: Variant,
    pred: Tensor,
    prob: Tensor,
    mode_valid: Tensor | None = None,
    *,
    options: MetricConfig | None = None,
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
