"""Checkpoint evaluation through Lightning's predict loop (needs ``ontrack[train]``).

:func:`predict_rows` runs a model over samples and returns the scored rows of every process,
merged (:class:`PredictedRows`); :func:`~ontrack.evaluate.evaluate_checkpoint` builds the
evaluation directory around it.

Each process runs the model over its share of the samples (a disjoint, unpadded
:class:`~lightning.pytorch.overrides.distributed.UnrepeatedDistributedSampler` shard under DDP),
scores every batch with :func:`~ontrack.scoring.scores.score_batch` (the same scorer as
prediction files) and, under DDP, writes its rows to ``OUT/.ranks/rank-<r>.*.parquet``; the
process of global rank 0 merges them in the source's order into the evaluation directory and
removes the rank files. A single process hands its rows to the same merge in memory (no rank
files: they would only be written and read back). So one process and ``N`` processes write the
same ``per_sample.parquet`` (the rows and their merge: :mod:`ontrack.evaluate._rank_rows`).

The scene attack: :class:`EvaluationModule` takes a ``variants`` function that turns a
batch into the list of :class:`~ontrack.scoring.scores.Variant` to predict and score (by
default only the original batch); :class:`AttackVariants` is the one ``--attack`` uses (the
original batch, then :func:`ontrack.attack.attack_batch`'s copies, so the data is read once and
the model predicts on every attacked batch). Predictions on attacked variants go to
:data:`~ontrack.formats.evaluation.files.ATTACKED_PREDICTIONS_FILE`, predictions.parquet keeps the
original scenes only.
"""

from __future__ import annotations

import os
import shutil
import time
import warnings
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import lightning as L
import pyarrow as pa
import torch
import torch.distributed as dist
from lightning.pytorch.callbacks import RichProgressBar
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader

from ontrack.data.batch import AgentBatch
from ontrack.data.samples import AgentSample, collate_samples
from ontrack.evaluate._rank_rows import ORDER_COLUMN, RANKS_DIR, RankPart, merge_parts
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    NO_ATTACK,
    PROBABILITY_TOLERANCE,
    SAMPLE_ID_COLUMN,
)
from ontrack.formats.predictions.reading import PredictionFileError
from ontrack.metrics import MetricConfig
from ontrack.models.base import TrajectoryModel
from ontrack.scoring.scores import (
    SCORE_DTYPE,
    Variant,
    prediction_rows,
    score_batch,
)
from ontrack.training.datamodule import SampleListDataset

if TYPE_CHECKING:
    from ontrack.evaluate.options import EvaluationOptions

__all__ = [
    "AttackVariants",
    "EvaluationModule",
    "PredictedRows",
    "global_rank",
    "indexed_samples",
    "predict_collate",
    "predict_rows",
]


def indexed_samples(samples: Sequence[AgentSample]) -> list[AgentSample]:
    """The samples, each carrying its position in ``samples`` (``extras[ORDER_COLUMN]``).

    The position is what the rows of every process are merged by (shallow copies: the
    arrays are shared).
    """
    return [replace(s, extras={**s.extras, ORDER_COLUMN: i}) for i, s in enumerate(samples)]


def predict_collate(attacked: bool) -> Callable[[Sequence[AgentSample]], AgentBatch]:
    """The collation of the predict loop: float32 model inputs, maps in the scoring dtype.

    The maps are cast once from the samples' own arrays to :data:`SCORE_DTYPE` (float32
    arrays widen exactly, so the scores are those of widening a float32 batch), and scoring
    does not convert them per batch. With the scene attack (``attacked``) the maps stay float32:
    the warps compute in the batch's dtype, as they always have.
    """
    map_dtype = torch.float32 if attacked else SCORE_DTYPE
    return partial(collate_samples, dtype=torch.float32, map_dtype=map_dtype)


class _PredictData(L.LightningDataModule):
    def __init__(
        self, samples: Sequence[AgentSample], batch_size: int, num_workers: int, attacked: bool
    ) -> None:
        super().__init__()
        self.samples = list(samples)
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.attacked = attacked

    def predict_dataloader(self) -> DataLoader[AgentBatch]:
        dataset = SampleListDataset(indexed_samples(self.samples))
        sampler: Any = None
        if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
            sampler = UnrepeatedDistributedSampler(dataset, shuffle=False)
        loader: DataLoader[Any] = DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=False,
            sampler=sampler,
            num_workers=self.num_workers,
            collate_fn=predict_collate(self.attacked),
        )
        return loader

    def transfer_batch_to_device(
        self, batch: Any, device: torch.device, dataloader_idx: int
    ) -> Any:
        if isinstance(batch, AgentBatch):
            return batch.to(device)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)


class AttackVariants:
    """The ``variants`` hook of the scene attack: the original batch, then each attacked copy.

    Args:
        variants: the ``(kind, power)`` pairs (:func:`ontrack.attack.parse_variants`).
        speed_correction: slow each target down to the variant's feasibility limit.
        protocol: what is warped (:class:`ontrack.attack.AttackProtocol`'s value).
    """

    def __init__(
        self,
        variants: Sequence[tuple[str, float]],
        speed_correction: bool,
        protocol: str = "faithful",
    ) -> None:
        if not variants:
            raise ValueError("--attack: expected at least one variant")
        self.variants = [(str(k), float(p)) for k, p in variants]
        self.speed_correction = speed_correction
        self.protocol = protocol

    def __call__(self, batch: AgentBatch) -> list[Variant]:
        """``[Variant(NO_ATTACK, 0, batch), Variant(kind, power, attacked batch), ...]``."""
        from ontrack.attack import attack_batch

        attacked = attack_batch(
            batch, self.variants, speed_correction=self.speed_correction, protocol=self.protocol
        )
        return [Variant(NO_ATTACK, 0.0, batch), *attacked]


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
        options: MetricConfig | None = None,
        variants: Callable[[AgentBatch], list[Variant]] | None = None,
        strict: bool = False,
    ) -> None:
        super().__init__()
        self.model = model
        self.out_dir = str(out_dir)
        self.options = options or MetricConfig()
        self.variants = variants
        self.strict = strict
        self._rows: list[dict[str, Any]] = []
        self._predictions: list[dict[str, Any]] = []
        self._attacked: list[dict[str, Any]] = []
        self._speed_corrected = 0
        self._normalised = 0
        self._modes: Counter[int] = Counter()
        #: This process's rows after the predict epoch when it is the only process.
        self.part: RankPart | None = None

    def predict_step(self, batch: AgentBatch, batch_idx: int) -> int:
        """Predict every variant of ``batch`` and keep its rows; returns the rows added."""
        variants = self.variants(batch) if self.variants else [Variant(NO_ATTACK, 0.0, batch)]
        order = [int(e[ORDER_COLUMN]) for e in batch.extras]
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
            rows[ORDER_COLUMN] = [(o, k) for o in order]
            self._rows.append(rows)
            modes = pred.shape[1]
            if v.kind != NO_ATTACK:
                self._speed_corrected += sum(
                    float(e.get("attack_speed_scale", 1.0)) < 1.0 for e in v.batch.extras
                )
                a_rows = prediction_rows(v.batch, pred, prob)
                a_rows[ATTACK_COLUMNS[0]] = [v.kind] * len(a_rows[SAMPLE_ID_COLUMN])
                a_rows[ATTACK_COLUMNS[1]] = [float(v.power)] * len(a_rows[SAMPLE_ID_COLUMN])
                a_rows[ORDER_COLUMN] = [(o, k) for o in order for _ in range(modes)]
                self._attacked.append(a_rows)
            else:
                self._normalised += int(off.sum())
                self._modes[int(pred.shape[1])] += v.batch.batch_size
                p_rows = prediction_rows(v.batch, pred, prob)
                p_rows[ORDER_COLUMN] = [o for o in order for _ in range(modes)]
                self._predictions.append(p_rows)
        return len(order) * len(variants)

    def on_predict_epoch_end(self) -> None:
        """Keep this process's rows as tables; under DDP write them, then wait for every process."""
        part = RankPart.from_rows(
            self._rows,
            self._predictions,
            self._attacked,
            {
                "normalised_probabilities": self._normalised,
                "speed_corrected": self._speed_corrected,
                "mode_counts": {str(k): v for k, v in self._modes.items()},
            },
        )
        self._rows, self._predictions, self._attacked = [], [], []
        if self.trainer.world_size == 1:
            self.part = part
            return
        ranks = Path(self.out_dir) / RANKS_DIR
        ranks.mkdir(parents=True, exist_ok=True)
        part.write(ranks, self.trainer.global_rank)
        self.trainer.strategy.barrier("ontrack-evaluation-rows")


def global_rank() -> int:
    """This process's global rank as the launcher set it (0 outside a distributed launch)."""
    for var in ("RANK", "SLURM_PROCID", "LOCAL_RANK"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


@dataclass(frozen=True)
class PredictedRows:
    """The rows of every process of a predict loop, merged into the source's order.

    Attributes:
        per_sample: the rows of per_sample.parquet (one per sample and variant).
        predictions: the predictions on the original scenes (predictions.parquet's rows).
        attacked: the predictions on the attacked variants (None without attack).
        normalised_probabilities: predictions whose probabilities were rescaled to sum 1.
        speed_corrected: attacked rows whose target was slowed down.
        mode_counts: modes (as a string) -> predictions.
        seconds: the predict loop's wall time.
    """

    per_sample: pa.Table
    predictions: pa.Table
    attacked: pa.Table | None
    normalised_probabilities: int
    speed_corrected: int
    mode_counts: dict[str, int]
    seconds: float


def predict_rows(
    model: TrajectoryModel,
    samples: Sequence[AgentSample],
    out_dir: Path,
    options: EvaluationOptions,
) -> PredictedRows | None:
    """Predict and score ``samples`` with Lightning's predict loop (one process or DDP).

    Args:
        model: the model (eval mode).
        samples: the samples to score, in the source's order.
        out_dir: the evaluation directory (under DDP, each process's rows pass through
            ``out_dir/.ranks``, removed after the merge).
        options: batch size, workers, device, processes, strategy, metric options,
            strictness and the attack variants.

    Returns:
        The merged rows on the process of global rank 0, None on the others.
    """
    from ontrack.training.notices import ignore_known_warnings, quiet_known_notices

    variants = (
        AttackVariants(options.attack, options.speed_correction, options.attack_protocol)
        if options.attack
        else None
    )
    module = EvaluationModule(model, out_dir, options.metric_options, variants, options.strict)
    quiet_known_notices()
    trainer = L.Trainer(
        accelerator="gpu" if options.device == "cuda" else options.device,
        devices=options.devices,
        num_nodes=options.num_nodes,
        strategy=options.strategy,
        precision="32-true",
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        enable_progress_bar=options.progress,
        # The Rich bar of every ontrack command (ontrack.progress), not Lightning's default.
        callbacks=[RichProgressBar()] if options.progress else [],
        use_distributed_sampler=False,
    )
    data = _PredictData(samples, options.batch_size, options.num_workers, variants is not None)
    start = time.perf_counter()
    with warnings.catch_warnings():
        ignore_known_warnings()
        trainer.predict(module, datamodule=data, return_predictions=False)
    seconds = time.perf_counter() - start
    if not trainer.is_global_zero:
        return None
    if module.part is not None:  # one process: its rows never went to disk
        parts = [module.part]
    else:
        ranks = out_dir / RANKS_DIR
        parts = RankPart.read_all(ranks)
        shutil.rmtree(ranks)
    per_sample, predictions, attacked, info = merge_parts(parts)
    return PredictedRows(
        per_sample,
        predictions,
        attacked,
        normalised_probabilities=info["normalised_probabilities"],
        speed_corrected=info["speed_corrected"],
        mode_counts=info["mode_counts"],
        seconds=seconds,
    )
