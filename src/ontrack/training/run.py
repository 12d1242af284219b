"""Training runs: compose the configuration, validate it, train, write the run directory.

:func:`~ontrack.training.compose.compose_config` builds the configuration (Hydra);
:func:`prepare_run` validates it into :class:`~ontrack.training.settings.RunSettings` and picks
the run directory before anything is built; :func:`train` runs it with the ``Trainer`` of
:func:`~ontrack.training.trainer.build_trainer`.

A run directory holds::

    config.yaml          the resolved configuration (evaluation settings included)
    checkpoints/last.ckpt  every ``trainer.checkpoint_every_n_steps`` steps and at the end
    checkpoints/best.ckpt  the best ``eval.monitor`` seen at validation
    logs/metrics.csv     Lightning CSV logs (on resume: cut back to the checkpoint's step, then
                         appended to, so that each step is logged once)
    metrics.json         written last: final validation metrics, the split and checkpoint
                         they come from, and the evaluation settings; marks the run finished

``config.yaml`` (and ``--show``) holds the settings as the run uses them: the model's kwargs
with the horizon the data asks for, the trainer's epoch limit as it applies (-1 under a step
budget). Checkpoints describe their own model and sample settings
(:mod:`ontrack.training.checkpoint_model`).

Runs never destroy results (:mod:`ontrack.training.rundir`): a finished run is never re-entered,
``resume`` continues only an unfinished run (a killed one continues from its last checkpoint
with the step counter, optimiser, schedule and callbacks restored) with the same model and data
settings, and without ``run_dir`` the same command run twice gives two directories,
``runs/<model>-<aux>-<hash>`` and ``...-2``; two started together claim one each. SIGINT or
SIGTERM stop a run with a checkpoint (:class:`~ontrack.training.trainer.InterruptGuard`).
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

from ontrack.data.split import EmptySplitError
from ontrack.io import atomic_write_json, atomic_write_text
from ontrack.models.base import TrajectoryModel
from ontrack.models.registry import build_model
from ontrack.training.checkpoint_model import (
    DESCRIPTION_KEY,
    CheckpointError,
    CheckpointModel,
    read_checkpoint,
)
from ontrack.training.compose import compose_config, config_diff, to_yaml
from ontrack.training.data import TrainingDataModule, build_datamodule, run_sample_config
from ontrack.training.module import (
    TrajectoryLightningModule,
    load_model_weights,
    plain_config,
)
from ontrack.training.notices import ignore_known_warnings
from ontrack.training.rundir import (
    check_same_run,
    choose_run_dir,
    claimed_run_dir,
    finished_summary,
    is_ddp_child,
    resumes,
    run_name,
    run_state,
)
from ontrack.training.schema import parse_settings
from ontrack.training.settings import ConfigError, ResumeMode, RunSettings
from ontrack.training.trainer import (
    InterruptGuard,
    RunInterruptedError,
    bare_cpu_trainer,
    build_trainer,
    truncate_log,
)

__all__ = [
    "RunInterruptedError",
    "RunResult",
    "build_module",
    "build_trainer",
    "compose_config",
    "evaluate",
    "prepare_run",
    "train",
]


def prepare_run(
    overrides: Sequence[str] = (), *, finetune_from: str | os.PathLike[str] | None = None
) -> tuple[RunSettings, dict[str, Any]]:
    """Compose and validate a run; nothing is built or trained.

    Args:
        overrides: ``key=value`` overrides.
        finetune_from: for ``ontrack finetune``: the checkpoint whose model weights start the
            run. Unless an override names ``model``, the model configuration is the checkpoint's.

    Returns:
        The validated settings and the resolved configuration (plain containers).

    Raises:
        ConfigError: naming the first invalid key.
    """
    overrides = list(overrides)
    if finetune_from is not None:
        ckpt = Path(finetune_from)
        if not ckpt.is_file():
            raise ConfigError("finetune.checkpoint", f"checkpoint {ckpt} does not exist")
        overrides.append(f"finetune.checkpoint={ckpt.resolve()}")
    cfg = compose_config(overrides)
    if finetune_from is not None and not any(o.lstrip("+~").startswith("model") for o in overrides):
        saved = _checkpoint_config(Path(finetune_from))
        if isinstance(saved.get("model"), dict):
            cfg["model"] = saved["model"]
    explicit = cfg.get("run_dir") not in (None, "")
    if not explicit:
        cfg["run_dir"] = str(Path("runs") / run_name(cfg))
    requested = cfg.get("resume")
    # parse_settings checks resume=true against one directory; choose_run_dir does it all.
    if str(requested).lower() == "true":
        cfg["resume"] = "auto"
    settings = parse_settings(cfg, finetune=finetune_from is not None)
    resume: ResumeMode = "true" if str(requested).lower() == "true" else settings.resume
    if is_ddp_child():
        # A DDP process started by rank 0 (which created the directory): the same choice,
        # except that the directory rank 0 just started is this run's, not a run to protect.
        resume = "auto" if resume == "false" else resume
    choice = choose_run_dir(settings.run_dir, explicit=explicit, resume=resume)
    for previous in choice.finished:
        print(f"finished run: {finished_summary(previous)}; not re-entered", file=sys.stderr)
    if choice.run_dir != settings.run_dir:
        print(f"this run: {choice.run_dir}", file=sys.stderr)
    if run_state(choice.run_dir) == "unfinished" and not is_ddp_child():
        check_same_run(choice.run_dir, settings)  # before anything is built or written
    cfg["resume"] = resume
    auto = None if explicit else Path(str(cfg["run_dir"]))
    settings = replace(settings, run_dir=choice.run_dir, resume=resume, auto_run_dir=auto)
    cfg["run_dir"] = str(settings.run_dir)
    return settings, config_as_used(cfg, settings)


def config_as_used(
    cfg: Mapping[str, Any], settings: RunSettings | None = None, *, finetune: bool = False
) -> dict[str, Any]:
    """A composed configuration as the run applies it: what ``config.yaml`` and ``--show`` hold.

    The model as built (the data's horizon included), the trainer's limits and the optimiser
    as they apply (``max_epochs: -1`` under a step budget, fine-tuning's schedule), so that a
    saved configuration compares equal to the composition that made it.

    Args:
        cfg: the composed configuration.
        settings: its parsed settings (parsed here when None).
        finetune: parse it as a fine-tuning run.

    Raises:
        ConfigError: naming the first invalid key (when ``settings`` is None).
    """
    if settings is None:
        settings = parse_settings(cfg, finetune=finetune)
    used = dict(cfg)
    for group in ("model", "trainer", "optim"):
        used[group] = plain_config(asdict(getattr(settings, group)))
    return used


def _checkpoint_config(path: Path) -> dict[str, Any]:
    try:
        ckpt = read_checkpoint(path)
    except (FileNotFoundError, CheckpointError) as exc:
        raise ConfigError("finetune.checkpoint", str(exc)) from None
    hp = ckpt.get("hyper_parameters", {})
    return dict(hp) if isinstance(hp, Mapping) else {}


# ------------------------------------------------------------------------------------ build


def build_module(
    settings: RunSettings, config: Mapping[str, Any] | None = None
) -> TrajectoryLightningModule:
    """The model wrapped in a :class:`TrajectoryLightningModule` for ``settings``."""
    m = settings.model
    try:
        model: TrajectoryModel = build_model(m.name, m.preset, **m.kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError("model.kwargs", str(exc)) from exc
    sample = run_sample_config(settings.data, model.future_steps)
    described = CheckpointModel.of(m.name, m.preset, m.kwargs, model, sample)
    config = {**(config or {}), DESCRIPTION_KEY: described.to_dict()}
    return TrajectoryLightningModule(
        model,
        settings.aux,
        settings.optim,
        miss_threshold=settings.eval.miss_threshold,
        coverage_threshold=settings.eval.coverage_threshold,
        train_metrics=settings.eval.train_metrics,
        config=config,
    )


def _datamodule(settings: RunSettings, model: TrajectoryModel) -> TrainingDataModule:
    dtype = torch.float64 if settings.trainer.precision.startswith("64") else torch.float32
    return build_datamodule(settings.data, future_steps=model.future_steps, dtype=dtype)


# -------------------------------------------------------------------------------------- run


@dataclass(frozen=True)
class RunResult:
    """What :func:`train` produced.

    Attributes:
        run_dir: the run directory.
        metrics: final validation metrics of the trained model.
        global_step: optimiser steps taken in total (resumed runs included).
        resumed_from: the checkpoint the run resumed from, if any.
        best_checkpoint: path of ``best.ckpt`` (empty if no validation ran).
        seconds: wall time of this invocation.
        module: the trained module (final weights).
    """

    run_dir: Path
    metrics: dict[str, float]
    global_step: int
    resumed_from: str | None
    best_checkpoint: str
    seconds: float
    module: TrajectoryLightningModule = field(repr=False, compare=False)


def evaluate(
    module: TrajectoryLightningModule,
    datamodule: L.LightningDataModule,
    trainer: L.Trainer | None = None,
) -> dict[str, float]:
    """Validation metrics of ``module`` on ``datamodule``'s validation set (one pass)."""
    if trainer is None:
        trainer = bare_cpu_trainer()
    trainer.validate(module, datamodule=datamodule, verbose=False)
    return module.last_validation


def train(
    settings: RunSettings,
    config: Mapping[str, Any],
    *,
    callbacks: Sequence[Callback] = (),
    print_summary: bool = True,
) -> RunResult:
    """Run a validated training (or fine-tuning) run and write its run directory.

    Args:
        settings: from :func:`prepare_run`.
        config: the resolved configuration (saved as ``config.yaml`` and in checkpoints).
        callbacks: extra Lightning callbacks.
        print_summary: print the metrics table at the end.

    The run directory is claimed first (:func:`~ontrack.training.rundir.claimed_run_dir`);
    from then on SIGINT and SIGTERM stop the run with a resumable ``last.ckpt``
    (:class:`~ontrack.training.trainer.InterruptGuard`).

    Raises:
        RunInterruptedError: after SIGINT or SIGTERM (the step and whether it was saved).
        ConfigError: the run directory cannot take the run (held by another process, another
            run's), or an empty split.
    """
    guard = InterruptGuard(settings.last_checkpoint)
    guard.install()  # from here on: data loading and setup included
    try:
        with claimed_run_dir(settings) as claimed:
            if claimed.run_dir != settings.run_dir:
                config = {**config, "run_dir": str(claimed.run_dir)}
                guard.checkpoint = claimed.last_checkpoint
            try:
                return _train(claimed, config, guard, callbacks, print_summary)
            except RunInterruptedError as exc:
                exc.run_dir = claimed.run_dir
                raise
    finally:
        guard.restore()


def _train(
    settings: RunSettings,
    config: Mapping[str, Any],
    guard: InterruptGuard,
    callbacks: Sequence[Callback],
    print_summary: bool,
) -> RunResult:
    """:func:`train` in its claimed run directory, with ``guard`` handling the signals."""
    start = time.perf_counter()
    last = settings.last_checkpoint
    resume = resumes(settings.run_dir, last, settings.resume)
    module, datamodule, trainer = _build_run(settings, config, [guard, *callbacks], resume)
    if trainer.is_global_zero:
        _write_run_config(settings.run_dir, config, resume, _checkpoint_step(last) if resume else 0)
    split = _check_split(datamodule, print_notes=trainer.is_global_zero)
    guard.check(None, saved=False)
    with warnings.catch_warnings():
        ignore_known_warnings()
        trainer.fit(module, datamodule=datamodule, ckpt_path=str(last) if resume else None)
        guard.check(int(trainer.global_step), saved=True)  # last.ckpt: written at the end
        metrics = evaluate(module, datamodule, trainer)
        guard.check(int(trainer.global_step), saved=True)
    result = RunResult(
        run_dir=settings.run_dir,
        metrics=metrics,
        global_step=int(trainer.global_step),
        resumed_from=str(last) if resume else None,
        best_checkpoint=_best_checkpoint(trainer),
        seconds=time.perf_counter() - start,
        module=module,
    )
    if trainer.is_global_zero:
        _write_run_metrics(settings, result, split, int(trainer.current_epoch))
        if print_summary:
            print_metrics(
                metrics,
                title=f"{settings.run_dir} (step {result.global_step})",
                source=f"{split['split']} split ({split['samples']} samples, by "
                f"{split['split_by']}), final weights ({last}); best.ckpt by "
                f"{settings.eval.monitor}: {result.best_checkpoint or 'none (no validation ran)'}",
            )
    return result


def _build_run(
    settings: RunSettings,
    config: Mapping[str, Any],
    callbacks: Sequence[Callback],
    resume: bool,
) -> tuple[TrajectoryLightningModule, TrainingDataModule, L.Trainer]:
    """Seed, then build the module (fine-tuning weights loaded), the data and the trainer."""
    L.seed_everything(settings.seed, workers=True, verbose=False)
    if settings.trainer.num_threads > 0:
        torch.set_num_threads(settings.trainer.num_threads)
    module = build_module(settings, config)
    if settings.finetune.checkpoint is not None and not resume:
        load_model_weights(module.model, settings.finetune.checkpoint)
    datamodule = _datamodule(settings, module.model)
    trainer = build_trainer(settings, callbacks=callbacks)
    return module, datamodule, trainer


def _write_run_config(
    run_dir: Path, config: Mapping[str, Any], resume: bool, resumed_step: int
) -> None:
    """Write ``config.yaml`` and cut the metrics log back to ``resumed_step``.

    A resumed run whose configuration changed gets a warning; the run logs every step from
    ``resumed_step`` on, so rows from there on would be doubled.
    """
    from omegaconf import OmegaConf

    run_dir.mkdir(parents=True, exist_ok=True)
    saved = run_dir / "config.yaml"
    if resume and saved.is_file():
        old = OmegaConf.to_container(OmegaConf.load(saved), resolve=False)
        previous = {str(k): v for k, v in old.items()} if isinstance(old, dict) else {}
        changes = config_diff(previous, dict(config))
        changes = [c for c in changes if not c.startswith(("resume", "run_dir"))]
        if changes:
            print(f"warning: resuming {run_dir} with a changed configuration: {changes}")
    atomic_write_text(saved, to_yaml(config))
    truncate_log(run_dir / "logs" / "metrics.csv", resumed_step)


def _best_checkpoint(trainer: L.Trainer) -> str:
    """Path of the monitored checkpoint (``best.ckpt``); empty if no validation ran."""
    best = ""
    for cb in trainer.checkpoint_callbacks:
        if isinstance(cb, ModelCheckpoint) and cb.monitor is not None:
            best = cb.best_model_path
    return best


def _write_run_metrics(
    settings: RunSettings, result: RunResult, split: Mapping[str, Any], epoch: int
) -> None:
    """Write ``metrics.json``: last, since its presence marks the run as finished."""
    last = settings.last_checkpoint
    payload = {
        "metrics": result.metrics,
        # Where the metrics come from: the final weights (= last.ckpt) on this split.
        "evaluated_on": {**split, "weights": str(last)},
        "global_step": result.global_step,
        "epoch": epoch,
        "resumed_from": result.resumed_from,
        "best_checkpoint": result.best_checkpoint,
        "last_checkpoint": str(last),
        "seconds": result.seconds,
        "model": asdict(settings.model),
        "aux": asdict(settings.aux),
        "evaluation": {
            **asdict(settings.eval),
            **asdict(settings.aux.margins),
            "data": asdict(settings.data),
        },
    }
    # ontrack.training.rundir reads a run with metrics.json as finished.
    atomic_write_json(
        settings.run_dir / "metrics.json", payload, non_finite="string", sort_keys=False
    )


def _checkpoint_step(path: Path) -> int:
    """The global step a run continues from when it resumes from ``path``."""
    return int(read_checkpoint(path, mmap=True).get("global_step", 0))


def _check_split(datamodule: TrainingDataModule, *, print_notes: bool) -> dict[str, Any]:
    """Load and split the data before training; an empty split is an error, a fallback said.

    Returns:
        ``split`` (``"val"``), ``split_by`` (``"recording"`` or ``"window"``), ``samples``
        (validation samples), ``train_samples`` and ``test_samples`` (held out, never seen:
        ``ontrack evaluate CKPT --split test``), for ``metrics.json`` and the summary.

    Raises:
        ConfigError: naming the data setting when a split would be empty.
    """
    try:
        datamodule.prepare_data()
        datamodule.setup("fit")
    except EmptySplitError as exc:
        key, _, message = str(exc).partition(": ")
        raise ConfigError(key, message) from exc
    split = datamodule.split
    assert split is not None
    if not split.train:
        raise ConfigError(
            "data.val_fraction", "1 leaves no training samples (use it to evaluate, not train)"
        )
    if split.note and print_notes:
        print(f"note: {split.note}")
    return {
        "split": "val",
        "split_by": split.by,
        "samples": len(split.val),
        "train_samples": len(split.train),
        "test_samples": len(split.test),
    }


def print_metrics(
    metrics: Mapping[str, float], title: str = "metrics", source: str | None = None
) -> None:
    """Print a metrics table with rich, then ``source`` (split, samples, checkpoint) unwrapped."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in metrics.items():
        table.add_row(name, f"{value:.4f}")
    Console().print(table)
    if source:
        print(f"metrics of: {source}")
