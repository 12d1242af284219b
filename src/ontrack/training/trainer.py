"""The Lightning ``Trainer`` of a run: checkpoints a kill cannot tear, CSV logs kept on resume.

:func:`build_trainer` makes a run's ``Trainer`` (``checkpoints/last.ckpt`` every
``trainer.checkpoint_every_n_steps`` steps and at the end, ``checkpoints/best.ckpt`` by
``eval.monitor``, ``logs/metrics.csv`` appended to on resume, after :func:`truncate_log` has
cut it back to the step the run continues from); :func:`bare_cpu_trainer` one for a single
validation pass outside a run.

Interrupts (:class:`InterruptGuard`): SIGINT (Ctrl-C) and SIGTERM stop a run at the end of the
training step that is running: ``last.ckpt`` is written there (with the full training state,
like the periodic ones), and :class:`RunInterruptedError` ends the run once that step is logged. A
second signal stops at once, without a checkpoint (never while one is being written). Under
DDP the decision is synchronised over the processes at every step, so all of them stop at the
same step.
"""

from __future__ import annotations

import csv
import io
import os
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import lightning as L
import torch
from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.callbacks import (
    Callback,
    LearningRateMonitor,
    ModelCheckpoint,
    RichProgressBar,
)
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.plugins.io import TorchCheckpointIO

from ontrack.io import atomic_write_bytes, atomic_write_text
from ontrack.training.notices import quiet_known_notices
from ontrack.training.settings import RunSettings

__all__ = [
    "AppendingCSVLogger",
    "AtomicCheckpointIO",
    "InterruptGuard",
    "RunInterruptedError",
    "RunProgressBar",
    "bare_cpu_trainer",
    "build_trainer",
    "truncate_log",
]

#: The signals that stop a run with a checkpoint.
INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM)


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


def truncate_log(path: Path, step: int) -> int:
    """Cut a run's ``metrics.csv`` back to the rows of steps before ``step``.

    A run continues from its checkpoint's global step (0 when it starts again without one),
    and logs every step from there again: rows at or after it are dropped so that the resumed
    log has each step once. The file is rewritten atomically, header kept; untouched when no
    row goes.

    Args:
        path: ``logs/metrics.csv`` (nothing to do when absent).
        step: the first step the run will log.

    Returns:
        The number of rows dropped.
    """
    if not path.is_file():
        return 0
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        header = list(reader.fieldnames or [])
        rows = list(reader)
    kept = [r for r in rows if r.get("step") not in (None, "") and int(float(r["step"])) < step]
    if len(kept) == len(rows):
        return 0
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=header, lineterminator="\n")
    writer.writeheader()
    writer.writerows(kept)
    atomic_write_text(path, text.getvalue())
    return len(rows) - len(kept)


class RunInterruptedError(Exception):
    """A run stopped by SIGINT or SIGTERM (:class:`InterruptGuard`).

    Attributes:
        signum: the signal.
        step: the global step the run stopped at (None: before training started).
        saved: ``last.ckpt`` holds the state at ``step``.
        run_dir: the run's directory (set by :func:`~ontrack.training.run.train`).
    """

    def __init__(self, signum: int, step: int | None, saved: bool) -> None:
        self.signum = signum
        self.step = step
        self.saved = saved
        self.run_dir: Path | None = None
        where = "before training started" if step is None else f"at step {step}"
        super().__init__(f"interrupted by {signal.Signals(signum).name} {where}")

    @property
    def exit_status(self) -> int:
        """The shell's status of a process ended by the signal: 130 for SIGINT, 143 SIGTERM."""
        return 128 + self.signum


class InterruptGuard(Callback):
    """SIGINT / SIGTERM stop the run after the current step, with a resumable checkpoint.

    :meth:`install` replaces the handlers of :data:`INTERRUPT_SIGNALS` (from the main thread;
    a SIGINT that the parent ignores stays ignored) and :meth:`restore` puts the previous ones
    back; the handlers only record the signal. At the end of the training step that is
    running, ``checkpoint`` is written (full state, as Lightning's periodic checkpoints), and
    at the next boundary (the next step, a validation or the end of fit)
    :class:`RunInterruptedError` is raised, so that the interrupted step is logged first. A
    second signal raises :class:`RunInterruptedError` at once (``saved=False``), except while
    the checkpoint is being written: then right after it.

    Args:
        checkpoint: where the checkpoint goes (``checkpoints/last.ckpt``).
    """

    def __init__(self, checkpoint: Path) -> None:
        self.checkpoint = checkpoint
        self.signum: int | None = None
        self.saved_step: int | None = None
        self._saving = False
        self._again = False
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        """Handle the interrupt signals here (a no-op outside the main thread)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for signum in INTERRUPT_SIGNALS:
            current = signal.getsignal(signum)
            if signum == signal.SIGINT and current is signal.SIG_IGN:
                continue  # started in the background by a shell: Ctrl-C is not for us
            self._previous.setdefault(signum, current)
            signal.signal(signum, self._handle)

    def restore(self) -> None:
        """Put back the handlers that :meth:`install` replaced."""
        if threading.current_thread() is not threading.main_thread():
            return
        for signum, handler in self._previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        self._previous = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
        elif self._saving:
            self._again = True
        else:
            raise RunInterruptedError(signum, None, saved=False)

    def check(self, step: int | None, saved: bool) -> None:
        """Raise :class:`RunInterruptedError` if a signal arrived (outside the training loop)."""
        if self.signum is not None:
            raise RunInterruptedError(self.signum, step, saved)

    def _requested(self, trainer: L.Trainer) -> bool:
        asked = self.signum is not None
        if trainer.world_size > 1:  # every process stops at the same step
            asked = bool(trainer.strategy.reduce_boolean_decision(asked, all=False))
            if asked and self.signum is None:
                self.signum = signal.SIGTERM
        return asked

    def _stop_if_saved(self) -> None:
        if self.saved_step is not None and self.signum is not None:
            raise RunInterruptedError(self.signum, self.saved_step, saved=True)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Take the signals back from Lightning (it installs a SIGTERM handler of its own)."""
        self.install()
        if self.signum is not None:
            raise RunInterruptedError(self.signum, None, saved=False)

    def on_train_batch_start(
        self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        """Stop before the next step once the interrupted one is saved and logged."""
        self._stop_if_saved()

    def on_validation_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Stop before a validation once the interrupted step is saved."""
        self._stop_if_saved()

    def on_train_batch_end(
        self,
        trainer: L.Trainer,
        pl_module: L.LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
    ) -> None:
        """Write the checkpoint at the end of the step during which a signal arrived."""
        if self.saved_step is not None or not self._requested(trainer):
            return
        self._saving = True
        try:
            trainer.save_checkpoint(self.checkpoint, weights_only=False)
        finally:
            self._saving = False
        self.saved_step = int(trainer.global_step)
        if self._again:
            self._stop_if_saved()


class RunProgressBar(RichProgressBar):
    """Lightning's rich progress bar, saying ``Epoch 3`` rather than ``Epoch 3/-2``.

    A run with a step budget (``trainer.max_steps``) has no epoch limit (``max_epochs=-1``);
    the bar then shows the step budget instead of a last epoch.
    """

    def _get_train_description(self, current_epoch: int) -> str:
        if self.trainer.max_epochs is not None and self.trainer.max_epochs >= 0:
            return super()._get_train_description(current_epoch)
        description = f"Epoch {current_epoch} (step budget {self.trainer.max_steps})"
        if len(self.validation_description) > len(description):
            description = f"{description:{len(self.validation_description)}}"
        return description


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
            monitor=settings.eval.monitor,
            mode=settings.eval.monitor_mode,
            save_top_k=1,
            enable_version_counter=False,
            auto_insert_metric_name=False,
        ),
        _FinalCheckpoint(ckpt_dir / "last.ckpt"),
        *callbacks,
    ]
    if t.enable_progress_bar:
        all_callbacks.append(RunProgressBar())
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
