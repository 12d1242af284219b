"""Checkpoint evaluation through Lightning's predict loop (needs ``ontrack[train]``).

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
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import lightning as L
import pyarrow.parquet as pq
import torch
import torch.distributed as dist
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader, Dataset

from ontrack.data.batch import AgentBatch
from ontrack.data.samples import AgentSample, SampleConfig, collate_samples
from ontrack.evaluate._rank_rows import ORDER_COLUMN, RANKS_DIR, RankPart, merge_parts
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    ATTACKED_PREDICTIONS_FILE,
    NO_ATTACK,
    PROBABILITY_TOLERANCE,
    SAMPLE_ID_COLUMN,
)
from ontrack.formats.predictions.reading import PredictionFileError
from ontrack.models.base import TrajectoryModel
from ontrack.scoring.scores import (
    SCORE_DTYPE,
    MetricOptions,
    Variant,
    build_summary,
    prediction_rows,
    score_batch,
    write_evaluation,
)

if TYPE_CHECKING:
    from ontrack.data.sources import LoadedSamples
    from ontrack.training.checkpoint_model import CheckpointModel

__all__ = [
    "AttackVariants",
    "EvaluationModule",
    "check_sample_settings",
    "checkpoint_sample_config",
    "load_checkpoint_model",
    "run_checkpoint",
    "select_run_split",
]


def load_checkpoint_model(
    checkpoint: str | os.PathLike[str],
) -> tuple[TrajectoryModel, dict[str, Any]]:
    """The model of a checkpoint written by ``ontrack train``, with its run configuration.

    The model is rebuilt from the checkpoint alone: its
    :class:`~ontrack.training.checkpoint_model.CheckpointModel` (name, preset, kwargs,
    horizon and modes), or, for a checkpoint written before it existed, its run configuration.

    Returns:
        ``(model in eval mode, hyper-parameters)``.

    Raises:
        FileNotFoundError: if the file does not exist.
        ValueError: if it describes no model (or a malformed one) or its weights do not fit.
    """
    from ontrack.training.checkpoint_model import read_checkpoint
    from ontrack.training.module import load_model_weights

    path = Path(checkpoint)
    ckpt = read_checkpoint(path)
    hparams = dict(ckpt.get("hyper_parameters", {}))
    model = _description(hparams, path).build(str(path))
    load_model_weights(model, path, ckpt)
    model.eval()
    return model, hparams


def _description(hparams: Mapping[str, Any], source: str | os.PathLike[str]) -> CheckpointModel:
    from ontrack.training.checkpoint_model import CheckpointModel

    return CheckpointModel.from_hparams(hparams, str(source))


def checkpoint_sample_config(hparams: Mapping[str, Any], model: TrajectoryModel) -> SampleConfig:
    """The sample settings a checkpoint was trained with (its description's, see above).

    A checkpoint without a recorded horizon takes the model's ``future_steps``.
    """
    sample = _description(hparams, "checkpoint").sample
    if sample.future_steps != model.future_steps:
        raise ValueError(
            f"checkpoint: its samples have {sample.future_steps} future steps, its model "
            f"predicts {model.future_steps}"
        )
    return sample


def check_sample_settings(
    checkpoint: str | os.PathLike[str],
    config: SampleConfig,
    data: str | os.PathLike[str],
    given: Mapping[str, Any] | None = None,
) -> None:
    """Refuse sample settings other than the checkpoint's, before any sample is read.

    A checkpoint's samples are cut with the settings it was trained with (``config``): a
    setting given for its evaluation (``--future-steps`` ...) must have the same value, and a
    prepared cache (``data``) must have been prepared with the same settings (its manifest's
    ``sample_config``); otherwise the same model would give other numbers without a word.

    Raises:
        ValueError: naming the checkpoint, the cache or the option, and each differing field
            with both values.
    """
    from ontrack.data.cache import read_manifest
    from ontrack.data.sources import is_cache_dir
    from ontrack.training.checkpoint_model import sample_differences

    trained = config.to_dict()
    for key, value in (given or {}).items():
        if key not in trained:
            raise ValueError(f"{key}: not a sample setting (known: {', '.join(trained)})")
        if value != trained[key]:
            raise ValueError(
                f"--{key.replace('_', '-')} {value}: {checkpoint} was trained with {key}="
                f"{trained[key]}, and its samples are cut with its own settings (leave it out)"
            )
    if is_cache_dir(data):
        cached = SampleConfig(**read_manifest(data)["sample_config"])
        differences = sample_differences(config, cached)
        if differences:
            raise ValueError(
                f"{data}: the cache was prepared with other sample settings than {checkpoint} "
                f"was trained with ({'; '.join(differences)}: checkpoint != cache); prepare a "
                "cache with the checkpoint's settings or evaluate the raw source"
            )


class _Indexed(Dataset[AgentSample]):
    """Samples that carry their position in the source (``extras["_order"]``) for merging."""

    def __init__(self, samples: Sequence[AgentSample]) -> None:
        self.samples = list(samples)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> AgentSample:
        s = self.samples[i]
        return replace(s, extras={**s.extras, ORDER_COLUMN: i})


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
    """

    def __init__(self, variants: Sequence[tuple[str, float]], speed_correction: bool) -> None:
        if not variants:
            raise ValueError("--attack: expected at least one variant")
        self.variants = [(str(k), float(p)) for k, p in variants]
        self.speed_correction = speed_correction

    def __call__(self, batch: AgentBatch) -> list[Variant]:
        """``[Variant(NO_ATTACK, 0, batch), Variant(kind, power, attacked batch), ...]``."""
        from ontrack.attack import attack_batch

        out = [Variant(NO_ATTACK, 0.0, batch)]
        for a in attack_batch(batch, self.variants, speed_correction=self.speed_correction):
            out.append(Variant(a.kind, a.power, a.batch))
        return out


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
    attack: Sequence[tuple[str, float]] = (),
    speed_correction: bool = False,
    split: str = "all",
    loaded: LoadedSamples | None = None,
    sample_settings: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """See :func:`ontrack.evaluate.evaluate_checkpoint` (``variants``: see the module docs).

    ``sample_settings``: sample settings the caller gave (``--future-steps`` ...); each must
    be the checkpoint's (:func:`check_sample_settings`).

    ``loaded``: the samples of ``data`` already loaded with the checkpoint's sample settings
    (:func:`checkpoint_sample_config`), so that a caller comparing loops over the same samples
    (``ontrack bench evaluation``) reads them once; ``limit`` then keeps their first ``limit``.
    """
    if attack and variants is not None:
        raise ValueError("attack and variants: give one of them (attack builds the variants)")
    if speed_correction and not attack:
        raise ValueError("--speed-correction: applies to attacked scenes; give --attack too")
    if attack:
        variants = AttackVariants(attack, speed_correction)
    from ontrack.data.sources import is_cache_dir, load_samples
    from ontrack.io import claim_output_dir

    start = time.perf_counter()
    with ExitStack() as claim:
        if _global_rank() == 0:
            out_dir = claim.enter_context(claim_output_dir(out))
        else:  # a process launched by DDP: rank 0 claimed the directory
            out_dir = Path(out)
            out_dir.mkdir(parents=True, exist_ok=True)
        model, hparams = load_checkpoint_model(checkpoint)
        config = checkpoint_sample_config(hparams, model)
        check_sample_settings(checkpoint, config, data, sample_settings)
        if loaded is None:
            loaded = load_samples(
                data,
                None if is_cache_dir(data) else config,
                format=format,
                options=options,
                limit=limit,
            )
        elif limit is not None:
            loaded = replace(loaded, samples=loaded.samples[:limit])
        samples = loaded.samples
        split_info: dict[str, Any] = {"side": "all"}
        not_in_split: dict[str, int] = {}
        if split != "all":
            samples, split_info, not_in_split = select_run_split(
                checkpoint, loaded.samples, split, str(data), by_time=not is_cache_dir(data)
            )
        if loaded.config.future_steps != model.future_steps:
            raise ValueError(
                f"{data}: samples have {loaded.config.future_steps} future steps, the checkpoint's "
                f"model predicts {model.future_steps}"
            )
        accelerator = "gpu" if device == "cuda" else device
        metric_options = MetricOptions()
        module = EvaluationModule(model, out_dir, metric_options, variants, strict)
        from ontrack.training.notices import ignore_known_warnings, quiet_known_notices

        quiet_known_notices()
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
        with warnings.catch_warnings():
            ignore_known_warnings()
            trainer.predict(
                module,
                datamodule=_PredictData(samples, batch_size, num_workers, variants is not None),
                return_predictions=False,
            )
        predict_seconds = time.perf_counter() - predict_start
        if not trainer.is_global_zero:
            return {}
        if module.part is not None:  # one process: its rows never went to disk
            parts = [module.part]
        else:
            ranks = out_dir / RANKS_DIR
            parts = RankPart.read_all(ranks)
            shutil.rmtree(ranks)
        per_sample, predictions, attacked, info = merge_parts(parts)
        scored = per_sample.num_rows
        counts = {
            "samples": len(samples),
            "skipped": dict(sorted(loaded.skipped.items())),
            "listing_skipped": loaded.listing_skipped,
            "map_undefined": dict(sorted(loaded.map_undefined.items())),
            "predictions": len(samples),
            "prediction_rows": predictions.num_rows,
            "predictions_matched": int(
                sum(k == NO_ATTACK for k in per_sample.column("attack_kind").to_pylist())
            ),
            "rows": scored,
            "samples_without_prediction": {},
            "predictions_without_sample": {},
            "malformed": {},
            "normalised_probabilities": info["normalised_probabilities"],
            "mode_counts": info["mode_counts"],
            "speed_corrected": info["speed_corrected"],
            "not_in_split": not_in_split,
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
            "attack": [f"{k}:{float(p):g}" for k, p in attack] if attack else None,
            "speed_correction": bool(speed_correction),
            "split": split_info,
        }
        summary = build_summary(name or out_dir.name, per_sample, counts, settings, start)
        summary["timing"]["predict_seconds"] = predict_seconds
        if attacked is not None:
            from ontrack.io import atomic_write_bytes

            atomic_write_bytes(
                out_dir / ATTACKED_PREDICTIONS_FILE, lambda f: pq.write_table(attacked, f)
            )
        write_evaluation(out_dir, per_sample, summary, predictions)
        return summary


def select_run_split(
    checkpoint: str | os.PathLike[str],
    samples: Sequence[AgentSample],
    side: str,
    source: str,
    *,
    by_time: bool = True,
) -> tuple[list[AgentSample], dict[str, Any], dict[str, int]]:
    """The samples on ``side`` of a checkpoint's training split, with what was left out.

    The split is the training run's (:class:`~ontrack.data.split.RunSplit` from the
    checkpoint, :func:`~ontrack.data.split.select_split`), so the user cannot give other
    fractions or another seed by mistake.

    Args:
        checkpoint: a ``.ckpt`` written by ``ontrack train``.
        samples: the samples of the evaluated source, in its order.
        side: ``"train"``, ``"val"`` or ``"test"``.
        source: the source's name (for messages).
        by_time: order a window fallback by time (in-memory extraction) rather than by sample
            order (a prepared cache), as the data module does.

    Returns:
        ``(chosen samples, summary["settings"]["split"], summary["counts"]["not_in_split"])``.

    Raises:
        EmptySplitError: (a ``ValueError``) when no sample is on ``side``, naming the source,
            the side and the run's fractions.
    """
    from ontrack.data.split import SIDES, RunSplit, select_split
    from ontrack.training.checkpoint_model import read_checkpoint

    run = RunSplit.from_checkpoint(read_checkpoint(checkpoint, mmap=True))
    keys = [str(s.extras["split_key"]) for s in samples]
    order = [float(s.timestamp) for s in samples] if by_time else None
    chosen, whole, note = select_split(keys, side, run, order=order, source=source)
    info: dict[str, Any] = {
        "side": side,
        "val_fraction": run.val_fraction,
        "test_fraction": run.test_fraction,
        "split_seed": run.seed,
        "by": whole.by,
        "recordings": {s: len({keys[i] for i in whole.side(s)}) for s in SIDES},
        "samples": {s: len(whole.side(s)) for s in SIDES},
        "moved": whole.moved,
        "note": note,
    }
    left_out = {s: len(whole.side(s)) for s in SIDES if s != side and whole.side(s)}
    return [samples[i] for i in chosen], info, left_out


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
