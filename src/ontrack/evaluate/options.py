"""How an evaluation runs: one record of options for checkpoints and prediction files.

:class:`EvaluationOptions` is what :func:`~ontrack.evaluate.evaluate_checkpoint` and
:func:`~ontrack.evaluate.evaluate_predictions` take besides what to evaluate, on what data and
where to write; ``ontrack evaluate`` builds it from its flags. Its messages name the flags.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from ontrack.metrics import MetricConfig

if TYPE_CHECKING:
    from ontrack.data.cache import ReaderOptions, SourceFormat

__all__ = ["SPLIT_SIDES", "EvaluationOptions"]

#: Values of :attr:`EvaluationOptions.split`: every sample, or one side of the training split.
SPLIT_SIDES = ("all", "train", "val", "test")


@dataclass(frozen=True)
class EvaluationOptions:
    """Options of an evaluation (the defaults are ``ontrack evaluate``'s).

    The options from ``device`` on apply to checkpoints only: a prediction file runs on no
    device, and refuses ``split``, ``attack`` and ``speed_correction``
    (:meth:`refuse_checkpoint_options`).

    Attributes:
        name: the evaluation's name (None: the output directory's name).
        limit: evaluate only the first ``limit`` samples of the source (None: all).
        batch_size: samples per batch (and per process).
        strict: any malformed or unmatched row or sample, or probabilities that do not sum to
            1, is an error instead of being counted (a checkpoint has only the last kind).
        progress: show a progress bar over the batches.
        sample_settings: sample settings given for this evaluation (``SampleConfig`` field ->
            value, e.g. ``{"future_steps": 60}``). A prediction file is scored on samples of a
            raw source cut with them (the defaults for the others; a prepared cache has its
            own); a checkpoint's samples are cut with its own training settings, and each
            given one must equal the checkpoint's.
        source_format: force the source's format (``"auto"``: recognise it).
        reader_options: options of the source readers (None: the defaults).
        metric_options: margins and thresholds of the metrics.
        device: Lightning accelerator (``"cpu"``, ``"gpu"``/``"cuda"``, ``"mps"``, ``"auto"``).
        devices: processes per node (Lightning ``devices``; an int, or ``"auto"``).
        num_nodes: nodes (Lightning ``num_nodes``).
        strategy: Lightning strategy (``"auto"``, ``"ddp"``, ...).
        num_workers: DataLoader workers per process.
        split: ``"all"`` or the side (``"train"``, ``"val"``, ``"test"``) of the checkpoint's
            own training split to score (:data:`SPLIT_SIDES`).
        attack: scene-attack variants ``(kind, power)`` scored next to the original scenes in
            the same pass over the data (:func:`ontrack.attack.parse_variants` reads a spec
            such as ``"all"``); empty: none.
        speed_correction: slow each attacked target's history down to its variant's
            feasibility limit (needs ``attack``; not with the paper protocol; always on, and
            set True, with the s-attack protocol).
        attack_protocol: what the attack warps (:class:`ontrack.attack.AttackProtocol`:
            ``"faithful"``, ontrack's, ``"paper"``, the paper's released code, or
            ``"s-attack"``, the original benchmark's); recorded in the summary next to the
            variants.

    Raises:
        ValueError: for a value out of range (``batch_size``, ``limit``, ``devices`` or
            ``num_nodes`` below 1, ``num_workers`` below 0), an unknown ``split`` side, an
            attack power that is not finite, or ``speed_correction`` without ``attack``.
    """

    name: str | None = None
    limit: int | None = None
    batch_size: int = 64
    strict: bool = False
    progress: bool = False
    sample_settings: Mapping[str, Any] = field(default_factory=dict)
    source_format: SourceFormat = "auto"
    reader_options: ReaderOptions | None = None
    metric_options: MetricConfig = field(default_factory=MetricConfig)
    device: str = "cpu"
    devices: int | str = 1
    num_nodes: int = 1
    strategy: str = "auto"
    num_workers: int = 0
    split: str = "all"
    attack: tuple[tuple[str, float], ...] = ()
    speed_correction: bool = False
    attack_protocol: str = "faithful"

    def __post_init__(self) -> None:
        for flag, value in (
            ("--batch-size", self.batch_size),
            ("--devices", self.devices),
            ("--num-nodes", self.num_nodes),
        ):
            if isinstance(value, int) and value < 1:
                raise ValueError(f"{flag} must be at least 1, got {value}")
        if self.num_workers < 0:
            raise ValueError(f"--workers must be 0 or more, got {self.num_workers}")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"--limit must be at least 1, got {self.limit}")
        if self.split not in SPLIT_SIDES:
            raise ValueError(f"--split {self.split}: expected one of {', '.join(SPLIT_SIDES)}")
        attack = tuple((str(kind), float(power)) for kind, power in self.attack)
        bad = [f"{k}:{p}" for k, p in attack if not math.isfinite(p)]
        if bad:
            raise ValueError(f"--attack {bad[0]}: expected a finite power in metres")
        object.__setattr__(self, "attack", attack)
        # read-only: the defaults are one shared instance
        object.__setattr__(self, "sample_settings", MappingProxyType(dict(self.sample_settings)))
        if self.speed_correction and not attack:
            raise ValueError("--speed-correction: applies to attacked scenes; give --attack too")
        object.__setattr__(self, "attack_protocol", self._checked_protocol(bool(attack)))

    def _checked_protocol(self, attacked: bool) -> str:
        from ontrack.attack import AttackProtocol

        names = ", ".join(p.value for p in AttackProtocol)
        try:
            protocol = AttackProtocol(self.attack_protocol)
        except ValueError:
            raise ValueError(
                f"--attack-protocol {self.attack_protocol}: expected one of {names}"
            ) from None
        if protocol is not AttackProtocol.FAITHFUL and not attacked:
            raise ValueError("--attack-protocol: applies to attacked scenes; give --attack too")
        if protocol is AttackProtocol.PAPER and self.speed_correction:
            raise ValueError(
                "--speed-correction: the paper protocol never corrects the speed "
                "(its released code does not)"
            )
        if protocol is AttackProtocol.S_ATTACK:
            # The original benchmark always slows the target down: recorded as such.
            object.__setattr__(self, "speed_correction", True)
        return protocol.value

    def refuse_checkpoint_options(self) -> None:
        """Refuse the options a prediction file cannot honour.

        A prediction file has no training split, and its predictions were made on the
        original scenes.

        Raises:
            ValueError: for ``split`` other than ``"all"``, or ``attack`` /
                ``speed_correction``, naming the flag.
        """
        if self.split != "all":
            raise ValueError(
                f"--split {self.split}: a predictions file has no training split; give the "
                "checkpoint (CKPT) to score one side of its split"
            )
        if self.attack or self.speed_correction:
            raise ValueError(
                "--attack / --speed-correction: prediction files are scored on the original "
                "scenes only (their predictions were made on unattacked inputs); evaluate a "
                "checkpoint (CKPT) with --attack instead"
            )
