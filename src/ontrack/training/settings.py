"""Typed training settings: what a run is, once its configuration is validated.

One frozen dataclass per configuration group (``ontrack/training/conf/``), with the defaults,
and, in each field's ``metadata["check"]`` (:func:`in_range`, :func:`one_of`), the range or
the choices that its type cannot say. The same dataclasses are the OmegaConf schema of their
groups (:mod:`ontrack.training.schema`, which also holds
:func:`~ontrack.training.schema.parse_settings`). Every invalid value is a :class:`ConfigError`
that names its key (``aux.weights.offroad: expected a number >= 0, got -1.0``).

The configuration tree::

    model:    name, preset, kwargs                    -> build_model(name, preset, **kwargs)
    optim:    name, lr, weight_decay, schedule, ...   -> optimiser and LR schedule
    aux:      type, preset, weights, margins          -> AuxiliaryLoss
    data:     dataset, source, cache_dir, batch_size, sample (SampleConfig fields), ...
    trainer:  accelerator, devices, num_nodes, strategy, precision, max_steps, ...
    eval:     miss_threshold, coverage_threshold, train_metrics, monitor
    finetune: checkpoint, lr, max_epochs, max_steps, schedule
    run_dir, seed, resume
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from ontrack.losses.auxiliary import AuxKind, DiversityGate, LossWeights
from ontrack.losses.config import PAPER_MARGINS, MapLossConfig
from ontrack.metrics import DEFAULT_MISS_THRESHOLD_M, METRIC_REGISTRY, METRICS

__all__ = [
    "AUX_TYPES",
    "PRECISIONS",
    "AuxSettings",
    "Check",
    "ConfigError",
    "DataSettings",
    "EvalSettings",
    "FinetuneSettings",
    "ModelSettings",
    "OptimSettings",
    "RunSettings",
    "TrainerSettings",
    "in_range",
    "one_of",
]

#: Auxiliary-loss configurations (``aux.type``).
AUX_TYPES: tuple[str, ...] = get_args(AuxKind)
#: Lightning precision strings accepted in ``trainer.precision``.
PRECISIONS = ("32-true", "32", "64-true", "64", "16-mixed", "bf16-mixed", "bf16-true")
OptimName = Literal["adam", "adamw"]
ScheduleName = Literal["constant", "multistep", "onecycle"]
Interval = Literal["epoch", "step"]
ResumeMode = Literal["auto", "true", "false"]
ACCELERATORS = ("cpu", "gpu", "cuda", "mps", "auto")
STRATEGIES = ("auto", "ddp", "ddp_spawn", "ddp_find_unused_parameters_true", "fsdp", "deepspeed")


class ConfigError(ValueError):
    """An invalid configuration value; the message starts with the offending key."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str]]:
        """Support pickling: a study's training worker process hands the error to its parent."""
        return (type(self), (self.key, self.message))


# ------------------------------------------------------------ checks a type cannot say

#: A field check: ``check(key, value)`` raises :class:`ConfigError` naming ``key``.
Check = Callable[[str, Any], None]


def in_range(
    low: float, high: float | None = None, *, above: bool = False, below: bool = False
) -> dict[str, Check]:
    """Field ``metadata``: a number (or each of a list) in ``[low, high]``.

    ``above`` / ``below`` open the ends; no ``high``: unbounded above.
    """

    def check(key: str, value: Any) -> None:
        values = value if isinstance(value, list) else [value]
        for v in values:
            if (v <= low if above else v < low) or (
                high is not None and (v >= high if below else v > high)
            ):
                if high is None:
                    kind = "an integer" if isinstance(v, int) else "a number"
                    want = f"{kind} {'>' if above else '>='} {low}"
                else:
                    top = "pi" if high == math.pi else high
                    want = f"a number in {'(' if above else '['}{low}, {top}{')' if below else ']'}"
                raise ConfigError(key, f"expected {want}, got {v}")

    return {"check": check}


def one_of(choices: Sequence[str], *, fold_case: bool = False) -> dict[str, Check]:
    """Field ``metadata``: a string (or each of a list) among ``choices``."""

    def check(key: str, value: Any) -> None:
        for v in value if isinstance(value, list) else [value]:
            if (str(v).lower() if fold_case else v) not in choices:
                raise ConfigError(key, f"expected one of {', '.join(choices)}; got {v!r}")

    return {"check": check}


_AT_LEAST_0 = in_range(0)
_AT_LEAST_1 = in_range(1)
_POSITIVE = in_range(0, above=True)


# ---------------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class ModelSettings:
    """Which model to build: ``build_model(name, preset, **kwargs)``.

    Attributes:
        name: registry name (``autobots``, ``wayformer``).
        preset: size preset (``paper``, ``tiny``).
        kwargs: constructor overrides (``d_model``, ``num_modes``, ...).
    """

    name: str = "autobots"
    preset: str = "paper"
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class OptimSettings:
    """Optimiser, learning-rate schedule and gradient clipping.

    Attributes:
        name: ``adam`` or ``adamw``.
        lr: base learning rate (the peak for ``onecycle``).
        weight_decay: weight decay (decoupled for AdamW).
        schedule: ``constant``, ``multistep`` (multiply by ``gamma`` at each milestone) or
            ``onecycle`` (cosine one-cycle over the whole run, peak ``lr``).
        milestones: epochs (or steps, with ``interval="step"``) of the multistep decay.
        gamma: multistep factor (0.5 halves).
        interval: unit of ``milestones``: ``epoch`` or ``step``.
        pct_start: fraction of the one-cycle run spent warming up.
        clip: gradient-norm clipping threshold (0 disables).
    """

    name: OptimName = "adam"
    lr: float = field(default=7.5e-4, metadata=_POSITIVE)
    weight_decay: float = field(default=0.0, metadata=_AT_LEAST_0)
    schedule: ScheduleName = "multistep"
    milestones: tuple[int, ...] = field(default=(10, 20, 30, 40, 50), metadata=_AT_LEAST_1)
    gamma: float = field(default=0.5, metadata=in_range(0, 1, above=True))
    interval: Interval = "epoch"
    pct_start: float = field(default=0.1, metadata=in_range(0, 1, above=True, below=True))
    clip: float = field(default=5.0, metadata=_AT_LEAST_0)


@dataclass(frozen=True)
class AuxSettings:
    """The auxiliary objective ``w_orig L + alpha (w_off L_off + w_dir L_dir - w_div L_div)``.

    Attributes:
        type: ``none``, ``offroad``, ``direction``, ``diversity`` or ``all``; the weights of the
            terms that ``type`` does not select are set to 0.
        weights: the resolved weights.
        margins: margins and thresholds of the terms and of the map metrics
            (``aux.margins``: ``offroad``, ``distance``, ``yaw``, ``min_step``, ``feasibility``).
        max_diversity_distance: optional clamp of each pair's time-averaged distance (keeps the
            unbounded diversity term in check); None leaves it unclamped.
        diversity_gate: ``barrier`` (default) or ``indicator``, see
            :class:`~ontrack.losses.AuxiliaryLoss`.
    """

    type: AuxKind = "none"
    weights: LossWeights = field(default_factory=LossWeights)
    margins: MapLossConfig = PAPER_MARGINS
    max_diversity_distance: float | None = None
    diversity_gate: DiversityGate = "barrier"


@dataclass(frozen=True)
class DataSettings:
    """Where samples come from and how they are batched.

    Attributes:
        dataset: ``synthetic``, ``nuscenes`` or ``av2`` (selects paper weight presets).
        source: a path or ``synthetic:N[:SEED]``; None for ``synthetic_scenes`` scenes.
        cache_dir: sample cache root, or None to extract in memory.
        format: source format forced on the readers (``auto`` detects).
        batch_size: samples per batch (per process).
        num_workers: DataLoader workers.
        val_fraction: fraction of recordings in validation.
        split_seed: seed of the recording -> split hash.
        test_fraction: fraction of recordings held out for testing (0: no test side).
        nuscenes_map_root: directory of nuScenes ``*_drivable_area.json`` for global-frame
            nuScenes scenes (the mini scenes); None uses one found under ``source``.
        synthetic_scenes: synthetic scenes when ``source`` is None.
        synthetic_seed: their base seed.
        sample: :class:`~ontrack.data.samples.SampleConfig` fields.
    """

    dataset: str = "synthetic"
    source: str | None = None
    cache_dir: str | None = None
    format: str = "auto"
    batch_size: int = field(default=32, metadata=_AT_LEAST_1)
    num_workers: int = field(default=0, metadata=_AT_LEAST_0)
    val_fraction: float = field(default=0.2, metadata=in_range(0, 1))
    split_seed: int = 0
    synthetic_scenes: int = field(default=64, metadata=_AT_LEAST_1)
    synthetic_seed: int = 0
    sample: dict[str, Any] = field(default_factory=dict)
    test_fraction: float = field(default=0.0, metadata=in_range(0, 1))
    nuscenes_map_root: str | None = None


@dataclass(frozen=True)
class TrainerSettings:
    """Lightning ``Trainer`` settings.

    Attributes:
        accelerator: ``cpu``, ``gpu``, ``auto``...
        devices: devices per node.
        num_nodes: nodes.
        strategy: ``auto``, ``ddp``, ``ddp_spawn``...
        precision: Lightning precision string (``32-true``, ``16-mixed`` on GPU, ``bf16-mixed``).
        max_epochs: epoch limit (-1: none, then ``max_steps`` must be set).
        max_steps: optimiser-step limit (-1: none); when > 0 it takes precedence and
            ``max_epochs`` is ignored.
        val_check_interval: validate every this many training batches (None: once per epoch).
        check_val_every_n_epoch: validate every this many epochs.
        limit_val_batches: validation batches per validation run (1.0: all).
        log_every_n_steps: logging period of training metrics.
        checkpoint_every_n_steps: write ``last.ckpt`` every this many optimiser steps.
        deterministic: ``torch.use_deterministic_algorithms``.
        num_threads: torch intra-op threads per process (0: leave the default).
        enable_progress_bar: show Lightning's progress bar.
    """

    accelerator: str = field(default="cpu", metadata=one_of(ACCELERATORS))
    devices: int = field(default=1, metadata=_AT_LEAST_1)
    num_nodes: int = field(default=1, metadata=_AT_LEAST_1)
    strategy: str = field(default="auto", metadata=one_of(STRATEGIES))
    precision: str = field(default="32-true", metadata=one_of(PRECISIONS))
    max_epochs: int = field(default=10, metadata=in_range(-1))
    max_steps: int = field(default=-1, metadata=in_range(-1))
    val_check_interval: int | None = field(default=None, metadata=_AT_LEAST_1)
    check_val_every_n_epoch: int = field(default=1, metadata=_AT_LEAST_1)
    limit_val_batches: float = field(default=1.0, metadata=_AT_LEAST_0)
    log_every_n_steps: int = field(default=10, metadata=_AT_LEAST_1)
    checkpoint_every_n_steps: int = field(default=50, metadata=_AT_LEAST_1)
    deterministic: bool = False
    num_threads: int = field(default=0, metadata=_AT_LEAST_0)
    enable_progress_bar: bool = True


@dataclass(frozen=True)
class EvalSettings:
    """Evaluation settings (saved next to the results they produce).

    Attributes:
        miss_threshold: final-point distance above which a sample is a miss, metres.
        coverage_threshold: a manoeuvre counts as covered when some mode's final point lies
            within this distance of its endpoint, metres.
        train_metrics: metrics updated on every training step (a cheap subset).
        monitor: validation metric that selects the best checkpoint, in the direction that
            :attr:`monitor_mode` says.
    """

    miss_threshold: float = field(default=DEFAULT_MISS_THRESHOLD_M, metadata=_POSITIVE)
    coverage_threshold: float = field(default=4.0, metadata=_POSITIVE)
    train_metrics: tuple[str, ...] = field(
        default=("min_ade", "min_fde", "miss_rate"), metadata=one_of(tuple(METRICS))
    )
    monitor: str = field(
        default="val/min_ade",
        metadata=one_of((*(f"val/{n}" for n in METRICS), "val/loss", "val/maneuver_coverage")),
    )

    @property
    def monitor_mode(self) -> Literal["min", "max"]:
        """``"max"`` where a larger monitored value is better, else ``"min"``.

        The metrics' direction is the registry's (``higher_is_better``: diversity); the
        manoeuvre coverage is better higher, the loss lower.
        """
        name = self.monitor.removeprefix("val/")
        if name in METRIC_REGISTRY:
            return "max" if METRIC_REGISTRY[name].higher_is_better else "min"
        return "max" if name == "maneuver_coverage" else "min"


@dataclass(frozen=True)
class FinetuneSettings:
    """Fine-tuning from a checkpoint: model weights only, fresh optimiser and schedule.

    Attributes:
        checkpoint: the checkpoint whose model weights initialise the run (None: from scratch).
        lr: learning rate of the fine-tuning run.
        max_epochs: its epochs.
        max_steps: its optimiser steps (-1: no step limit).
        schedule: its schedule (``constant`` by default).
    """

    checkpoint: str | None = None
    lr: float = field(default=2.0e-4, metadata=_POSITIVE)
    max_epochs: int = field(default=10, metadata=in_range(-1))
    max_steps: int = field(default=-1, metadata=in_range(-1))
    schedule: ScheduleName = "constant"


@dataclass(frozen=True)
class RunSettings:
    """Everything a training run needs, validated.

    Attributes:
        model: model to build.
        optim: optimiser (already the fine-tuning one for a fine-tuning run).
        aux: auxiliary objective.
        data: data.
        trainer: trainer (epochs / steps already the fine-tuning ones).
        eval: evaluation settings.
        finetune: fine-tuning settings (``checkpoint`` None for training from scratch).
        run_dir: output directory.
        seed: global seed.
        resume: ``auto`` (resume when ``run_dir`` holds ``last.ckpt``), ``true`` (must resume),
            ``false`` (start afresh).
        auto_run_dir: the automatic name ``runs/<name>`` when the user gave no ``run_dir``
            (``run_dir`` is then it or a free ``<name>-k`` next to it); None when ``run_dir``
            was given.
    """

    model: ModelSettings
    optim: OptimSettings
    aux: AuxSettings
    data: DataSettings
    trainer: TrainerSettings
    eval: EvalSettings
    finetune: FinetuneSettings
    run_dir: Path
    seed: int = 0
    resume: ResumeMode = "auto"
    auto_run_dir: Path | None = None

    @property
    def last_checkpoint(self) -> Path:
        """``<run_dir>/checkpoints/last.ckpt``."""
        return self.run_dir / "checkpoints" / "last.ckpt"
