"""Checkpoint evaluation through Lightning's predict loop (needs ``ontrack[train]``).

Each process runs the model over its share of the samples (a disjoint, unpadded
:class:`~lightning.pytorch.overrides.distributed.UnrepeatedDistributedSampler` shard under DDP),
scores every batch with :func:`~ontrack.evaluation.scoring.score_batch` (the same scorer as
prediction files) and writes its rows to ``OUT/.ranks/rank-<r>.*.parquet``; the process of
global rank 0 merges them in the source's order into the evaluation directory and removes the
rank files. So one process and ``N`` processes write the same ``per_sample.parquet``.

Room for the scene attack: :class:`EvaluationModule` takes a ``variants`` function that turns a
batch into the list of :class:`~ontrack.evaluation.scoring.Variant` to predict and score (by
default only the original batch).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import lightning as L
import pyarrow as pa
import pyarrow.parquet as pq
import torch
import torch.distributed as dist
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader, Dataset

from ontrack.data.batch import AgentBatch
from ontrack.data.samples import AgentSample, SampleConfig, collate_samples
from ontrack.evaluation.predictions import PredictionFileError
from ontrack.evaluation.schema import NO_ATTACK, PROBABILITY_TOLERANCE
from ontrack.evaluation.scoring import (
    MetricOptions,
    Variant,
    build_summary,
    per_sample_schema,
    prediction_rows,
    predictions_schema,
    rows_table,
    score_batch,
    write_evaluation,
)
from ontrack.models.base import TrajectoryModel

__all__ = ["EvaluationModule", "load_checkpoint_model", "run_checkpoint"]

_RANKS = ".ranks"
_ORDER = "_order"


def load_checkpoint_model(
    checkpoint: str | os.PathLike[str],
) -> tuple[TrajectoryModel, dict[str, Any]]:
    """The model of a checkpoint written by ``ontrack train``, with its run configuration.

    Raises:
        FileNotFoundError: if the file does not exist.
        ValueError: if it holds no model configuration or its weights do not fit.
    """
    from ontrack.models.registry import build_model
    from ontrack.training.module import load_model_weights

    path = Path(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    hparams = dict(ckpt.get("hyper_parameters", {})) if isinstance(ckpt, dict) else {}
    m = hparams.get("model")
    if not isinstance(m, Mapping) or "name" not in m:
        raise ValueError(
            f"checkpoint {path}: no model configuration in its hyper-parameters (was it written "
            "by ontrack train?)"
        )
    model = build_model(
        str(m["name"]), str(m.get("preset", "paper")), **dict(m.get("kwargs") or {})
    )
    load_model_weights(model, path)
    model.eval()
    return model, hparams


def checkpoint_sample_config(hparams: Mapping[str, Any], model: TrajectoryModel) -> SampleConfig:
    """The sample settings a checkpoint was trained with (future length from the model)."""
    data = hparams.get("data") or {}
    sample = dict(data.get("sample") or {}) if isinstance(data, Mapping) else {}
    sample.setdefault("future_steps", model.future_steps)
    return SampleConfig(**sample)


class _Indexed(Dataset[AgentSample]):
    """Samples that carry their position in the source (``extras["_order"]``) for merging."""

    def __init__(self, samples: Sequence[AgentSample]) -> None:
        self.samples = list(samples)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> AgentSample:
        s = self.samples[i]
        return replace(s, extras={**s.extras, _ORDER: i})


class _PredictData(L.LightningDataModule):
    def __init__(self, samples: Sequence[AgentSample], batch_size: int, num_workers: int) -> None:
        super().__init__()
        self.samples = list(samples)
        self.batch_size = batch_size
        self.num_workers = num_workers

    def predict_dataloader(self) -> DataLoader[AgentBatch]:
        dataset = _Indexed(self.samples)
        sampler: Any = None
        if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
            sampler = UnrepeatedDistributedSampler(dataset, shuffle=False)
        loader: DataLoader[Any] = DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=False,
            sampler=sampler,
            num_workers=self.num_workers,
            collate_fn=partial(collate_samples, dtype=torch.float32),
        )
        return loader

    def transfer_batch_to_device(
        self, batch: Any, device: torch.device, dataloader_idx: int
    ) -> Any:
        if isinstance(batch, AgentBatch):
            return batch.to(device)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)


class EvaluationModule(L.LightningModule):
    """Predict and score batches; write this process's rows at the end of the predict epoch.

    Args:
        model: the trained model.
        out_dir: the evaluation directory (rank files go to ``out_dir/.ranks``).
        options: metric margins and thresholds.
        variants: batch -> variants to score (default: the original batch only).
        strict: probabilities that do not sum to 1 raise instead of being normalised.
    """

    def __init__(
        self,
        model: TrajectoryModel,
        out_dir: str | os.PathLike[str],
        options: MetricOptions | None = None,
        variants: Callable[[AgentBatch], list[Variant]] | None = None,
        strict: bool = False,
    ) -> None:
        super().__init__()
        self.model = model
        self.out_dir = str(out_dir)
        self.options = options or MetricOptions()
        self.variants = variants
        self.strict = strict
        self._rows: list[dict[str, list[Any]]] = []
        self._predictions: list[dict[str, list[Any]]] = []
        self._normalised = 0
        self._modes: Counter[int] = Counter()

    def predict_step(self, batch: AgentBatch, batch_idx: int) -> int:
        """Predict every variant of ``batch`` and keep its rows; returns the rows added."""
        variants = self.variants(batch) if self.variants else [Variant(NO_ATTACK, 0.0, batch)]
        order = [int(e[_ORDER]) for e in batch.extras]
        for k, v in enumerate(variants):
            output = self.model(v.batch)
            pred = output.trajectories.detach().float()
            prob = output.probabilities.detach().double()
            total = prob.sum(1, keepdim=True)
            off = (total - 1).abs().squeeze(1) > PROBABILITY_TOLERANCE
            if bool(off.any()):
                if self.strict:
                    bad = v.batch.sample_id[int(off.nonzero()[0])]
                    raise PredictionFileError(
                        f"model output for sample {bad!r}: probabilities: sum to "
                        f"{float(total[off][0]):.6g}, not 1 (--strict)"
                    )
                prob = torch.where(off.unsqueeze(1), prob / total, prob)
            rows = score_batch(
                v.batch, pred, prob, kind=v.kind, power=v.power, options=self.options
            )
            rows[_ORDER] = [(o, k) for o in order]
            self._rows.append(rows)
            if v.kind == NO_ATTACK:
                self._normalised += int(off.sum())
                self._modes[int(pred.shape[1])] += v.batch.batch_size
                p_rows = prediction_rows(v.batch, pred, prob)
                modes = pred.shape[1]
                p_rows[_ORDER] = [o for o in order for _ in range(modes)]
                self._predictions.append(p_rows)
        return len(order) * len(variants)

    def on_predict_epoch_end(self) -> None:
        """Write this process's rows, then wait for every process."""
        rank = self.trainer.global_rank
        ranks = Path(self.out_dir) / _RANKS
        ranks.mkdir(parents=True, exist_ok=True)
        _write_rank(ranks, rank, self._rows, self._predictions, self._normalised, self._modes)
        self._rows, self._predictions = [], []
        self.trainer.strategy.barrier("ontrack-evaluation-rows")


def _with_order(
    rows: list[dict[str, list[Any]]], schema: pa.Schema, order_type: pa.DataType
) -> pa.Table:
    table = rows_table(rows, schema)
    order = [o for part in rows for o in part[_ORDER]]
    return table.append_column(_ORDER, pa.array(order, type=order_type))


def _write_rank(
    ranks: Path,
    rank: int,
    rows: list[dict[str, list[Any]]],
    predictions: list[dict[str, list[Any]]],
    normalised: int,
    modes: Counter[int],
) -> None:
    from ontrack.io import atomic_write_bytes, atomic_write_json

    pair = pa.struct([("sample", pa.int64()), ("variant", pa.int64())])
    per = rows_table(rows, per_sample_schema())
    order = [{"sample": o, "variant": k} for part in rows for o, k in part[_ORDER]]
    per = per.append_column(_ORDER, pa.array(order, type=pair))
    pred = _with_order(predictions, predictions_schema(), pa.int64())
    stem = f"rank-{rank:05d}"
    atomic_write_bytes(ranks / f"{stem}.per_sample.parquet", lambda f: pq.write_table(per, f))
    atomic_write_bytes(ranks / f"{stem}.predictions.parquet", lambda f: pq.write_table(pred, f))
    atomic_write_json(
        ranks / f"{stem}.json",
        {
            "normalised_probabilities": normalised,
            "mode_counts": {str(k): v for k, v in modes.items()},
        },
    )


def _merge(ranks: Path) -> tuple[pa.Table, pa.Table, int, Counter[str]]:
    per_parts = [pq.read_table(p) for p in sorted(ranks.glob("rank-*.per_sample.parquet"))]
    pred_parts = [pq.read_table(p) for p in sorted(ranks.glob("rank-*.predictions.parquet"))]
    per = pa.concat_tables(per_parts)
    flat = per.column(_ORDER).combine_chunks().flatten()
    per = per.append_column("_s", flat[0]).append_column("_v", flat[1])
    per = per.sort_by([("_s", "ascending"), ("_v", "ascending")])
    per = per.drop_columns([_ORDER, "_s", "_v"])
    pred = pa.concat_tables(pred_parts).sort_by([(_ORDER, "ascending")]).drop_columns([_ORDER])
    normalised = 0
    modes: Counter[str] = Counter()
    for p in sorted(ranks.glob("rank-*.json")):
        info = json.loads(p.read_text())
        normalised += int(info["normalised_probabilities"])
        modes.update({k: int(v) for k, v in info["mode_counts"].items()})
    return per, pred, normalised, modes


def _global_rank() -> int:
    for var in ("RANK", "SLURM_PROCID", "LOCAL_RANK"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


def run_checkpoint(
    checkpoint: str | os.PathLike[str],
    data: str,
    out: str | os.PathLike[str],
    *,
    batch_size: int = 64,
    device: str = "cpu",
    limit: int | None = None,
    name: str | None = None,
    strict: bool = False,
    devices: int | str = 1,
    num_nodes: int = 1,
    strategy: str = "auto",
    num_workers: int = 0,
    format: Any = "auto",
    options: Any = None,
    progress: bool = False,
    variants: Callable[[AgentBatch], list[Variant]] | None = None,
) -> dict[str, Any]:
    """See :func:`ontrack.evaluation.evaluate_checkpoint` (``variants``: see the module docs)."""
    from ontrack.data.sources import is_cache_dir, load_samples
    from ontrack.io import fresh_output_dir

    start = time.perf_counter()
    if _global_rank() == 0:
        out_dir = fresh_output_dir(out)
    else:  # a process launched by DDP: rank 0 created the directory
        out_dir = Path(out)
        out_dir.mkdir(parents=True, exist_ok=True)
    model, hparams = load_checkpoint_model(checkpoint)
    config = checkpoint_sample_config(hparams, model)
    loaded = load_samples(
        data, None if is_cache_dir(data) else config, format=format, options=options, limit=limit
    )
    if loaded.config.future_steps != model.future_steps:
        raise ValueError(
            f"{data}: samples have {loaded.config.future_steps} future steps, the checkpoint's "
            f"model predicts {model.future_steps}"
        )
    accelerator = "gpu" if device == "cuda" else device
    metric_options = MetricOptions()
    module = EvaluationModule(model, out_dir, metric_options, variants, strict)
    trainer = L.Trainer(
        accelerator=accelerator,
        devices=devices,
        num_nodes=num_nodes,
        strategy=strategy,
        precision="32-true",
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=progress,
        use_distributed_sampler=False,
    )
    predict_start = time.perf_counter()
    trainer.predict(
        module,
        datamodule=_PredictData(loaded.samples, batch_size, num_workers),
        return_predictions=False,
    )
    predict_seconds = time.perf_counter() - predict_start
    if not trainer.is_global_zero:
        return {}
    ranks = out_dir / _RANKS
    per_sample, predictions, normalised, modes = _merge(ranks)
    shutil.rmtree(ranks)
    scored = per_sample.num_rows
    counts = {
        "samples": len(loaded.samples),
        "skipped": dict(sorted(loaded.skipped.items())),
        "listing_skipped": loaded.listing_skipped,
        "predictions": len(loaded.samples),
        "prediction_rows": predictions.num_rows,
        "predictions_matched": int(
            sum(k == NO_ATTACK for k in per_sample.column("attack_kind").to_pylist())
        ),
        "rows": scored,
        "samples_without_prediction": {},
        "predictions_without_sample": {},
        "malformed": {},
        "normalised_probabilities": normalised,
        "mode_counts": dict(sorted(modes.items())),
    }
    model_cfg = hparams.get("model") or {}
    settings = {
        "data": str(data),
        "checkpoint": str(checkpoint),
        "predictions": None,
        "predictions_format": None,
        "prediction_steps": model.future_steps,
        "sample_config": loaded.config.to_dict(),
        "run_config": _plain(hparams),
        "model": model_cfg.get("name") if isinstance(model_cfg, Mapping) else None,
        "batch_size": batch_size,
        "device": device,
        "devices": devices,
        "num_nodes": num_nodes,
        "strategy": strategy,
        "limit": limit,
        "strict": strict,
        "metric_options": metric_options.to_dict(),
    }
    summary = build_summary(
        name or out_dir.name, per_sample, counts, settings, time.perf_counter() - start
    )
    summary["timing"]["predict_seconds"] = predict_seconds
    write_evaluation(out_dir, per_sample, summary, predictions)
    return summary


def _plain(value: Any) -> Any:
    """Hyper-parameters as JSON-able containers (anything else as its string)."""
    from ontrack.io import to_jsonable

    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    try:
        return to_jsonable(value)
    except TypeError:
        return str(value)
