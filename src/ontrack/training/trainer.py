"""The Lightning ``Trainer`` of a run: checkpoints a kill cannot tear, CSV logs kept on resume.

:func:`build_trainer` makes a run's ``Trainer`` (``checkpoints/last.ckpt`` every
``trainer.checkpoint_every_n_steps`` steps and at the end, ``checkpoints/best.ckpt`` by
``eval.monitor``, ``logs/metrics.csv`` appended to on resume); :func:`bare_cpu_trainer` one for
a single validation pass outside a run.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.callbacks import Callback, LearningRateMonitor, ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.plugins.io import TorchCheckpointIO

from ontrack.io import atomic_write_bytes
from ontrack.training.notices import quiet_known_notices
from ontrack.training.settings import RunSettings

__all__ = ["AppendingCSVLogger", "AtomicCheckpointIO", "bare_cpu_trainer", "build_trainer"]


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoint writes that a kill cannot tear (:func:`ontrack.io.atomic_write_bytes`).

    Lightning's default writes the file in place, so a process killed while ``last.ckpt`` is
    being rewritten would leave a truncated file and lose the run; here the previous checkpoint
    stays valid until the new one is complete.
    """

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None
    ) -> None:
        """Save ``checkpoint`` to ``path`` atomically (local filesystems)."""
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO: storage_options are not supported")
        target = Path(os.fspath(path))
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(target, lambda f: torch.save(checkpoint, f))


class _AppendingExperimentWriter(ExperimentWriter):
    """Lightning's CSV writer, appending to an existing ``metrics.csv`` instead of deleting it.

    Lightning removes the file when the log directory exists (a resumed run would lose its
    curve up to the kill); here the existing header is read back so that new rows (and new
    columns) are added to the rows already there.
    """

    def __init__(self, log_dir: str) -> None:
        super().__init__(log_dir)
        path = Path(self.metrics_file_path)
        if path.is_file():
            with open(path, newline="") as handle:
                header = next(csv.reader(handle), [])
            self.metrics_keys = sorted(header)

    def _check_log_dir_exists(self) -> None:
        """Keep what is there (the parent deletes ``metrics.csv``)."""


class AppendingCSVLogger(CSVLogger):
    """:class:`CSVLogger` whose ``metrics.csv`` survives a resumed run (rows are appended)."""

    @property
    @rank_zero_experiment
    def experiment(self) -> _AppendingExperimentWriter:
        """The writer (created on first use; a dummy on other ranks, like the parent's)."""
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingExperimentWriter(log_dir=self.log_dir)
        assert isinstance(self._experiment, _AppendingExperimentWriter)
        return self._experiment


class _FinalCheckpoint(Callback):
    """Writes ``last.ckpt`` when training ends (the step callback writes it every N steps)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        trainer.save_checkpoint(self.path, weights_only=False)  # full state: resumable


def build_trainer(
    settings: RunSettings, *, logger: bool = True, callbacks: Sequence[Callback] = ()
) -> L.Trainer:
    """The Lightning ``Trainer`` of ``settings`` (checkpoints and CSV logs in the run dir)."""
    quiet_known_notices()  # here, so that every process that trains has it (pool workers too)
    t = settings.trainer
    ckpt_dir = settings.run_dir / "checkpoints"
    monitor = settings.eval.monitor
    all_callbacks: list[Callback] = [
        ModelCheckpoint(
            dirpath=ckpt_dir,
            every_n_train_steps=t.checkpoint_every_n_steps,
            save_top_k=0,
            save_last=True,
            enable_version_counter=False,
        ),
        ModelCheckpoint(
            dirpath=ckpt_dir,
            filename="best",
            monitor=monitor,
            mode="max" if monitor.endswith("coverage") else "min",
            save_top_k=1,
            enable_version_counter=False,
            auto_insert_metric_name=False,
        ),
        _FinalCheckpoint(ckpt_dir / "last.ckpt"),
        *callbacks,
    ]
    loggers: Any = False
    if logger:
        all_callbacks.append(LearningRateMonitor(logging_interval="step"))
        loggers = AppendingCSVLogger(
            save_dir=str(settings.run_dir),
            name="",
            version="logs",
            flush_logs_every_n_steps=t.checkpoint_every_n_steps,
        )
    vci: Any = t.val_check_interval
    return L.Trainer(
        accelerator=t.accelerator,
        devices=t.devices,
        num_nodes=t.num_nodes,
        strategy=t.strategy,
        precision=t.precision,  # type: ignore[arg-type]
        max_epochs=t.max_epochs,
        max_steps=t.max_steps,
        val_check_interval=vci,
        check_val_every_n_epoch=None if vci is not None else t.check_val_every_n_epoch,
        # None is Lightning's "all batches" without its notice that 1.0 means all batches.
        limit_val_batches=None if t.limit_val_batches == 1.0 else t.limit_val_batches,
        log_every_n_steps=t.log_every_n_steps,
        gradient_clip_val=settings.optim.clip if settings.optim.clip > 0 else None,
        deterministic=t.deterministic,
        enable_progress_bar=t.enable_progress_bar,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        default_root_dir=str(settings.run_dir),
        logger=loggers,
        callbacks=all_callbacks,
        plugins=[AtomicCheckpointIO()],
    )


def bare_cpu_trainer() -> L.Trainer:
    """A one-device CPU Trainer with no logger, progress bar, summary or checkpoints (and quiet).

    For a single validation pass outside a training run
    (:func:`~ontrack.training.run.evaluate`, benchmarks).
    """
    quiet_known_notices()
    return L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        enable_checkpointing=False,
    )
