"""What a checkpoint says about its own model: enough to rebuild it and to cut its samples.

A checkpoint written by ``ontrack train`` holds, in its hyper-parameters under
:data:`DESCRIPTION_KEY`, a :class:`CheckpointModel`::

    checkpoint_model:
      format_version: 1
      model: {name: autobots, preset: tiny, kwargs: {future_steps: 80, ...}}
      future_steps: 80          # T of the built model
      num_modes: 6              # M of the built model
      sample: {history_steps: 21, future_steps: 80, num_agents: 16, polyline_points: 20, ...}

``model`` is the exact ``build_model(name, preset, **kwargs)`` call of the run (the horizon
that the data asked for included); ``sample`` is the
:class:`~ontrack.data.samples.SampleConfig` the training samples were cut with, whose
``history_steps``, ``num_agents``, ``polyline_points`` and ``max_polylines`` are the sizes of
the model's inputs. ``ontrack evaluate CKPT`` needs nothing else.

Checkpoints written before the description existed are read from their run configuration
(``hyper_parameters.model`` and ``hyper_parameters.data.sample``) with the rule the training
configuration applies (:func:`~ontrack.training.schema.model_with_data_horizon`: the model
predicts ``data.sample.future_steps`` unless its kwargs say otherwise), so they rebuild the
model they were trained with; :attr:`CheckpointModel.legacy` says so.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from ontrack.data.samples import SampleConfig
from ontrack.models.base import TrajectoryModel

__all__ = [
    "DESCRIPTION_KEY",
    "DESCRIPTION_VERSION",
    "CheckpointError",
    "CheckpointModel",
    "read_checkpoint",
    "sample_differences",
]

#: The hyper-parameter of a checkpoint that holds its :class:`CheckpointModel`.
DESCRIPTION_KEY = "checkpoint_model"
#: The format of :data:`DESCRIPTION_KEY` this version writes and reads.
DESCRIPTION_VERSION = 1


class CheckpointError(ValueError):
    """A file that is not a readable checkpoint of ``ontrack train`` (names the file)."""


def read_checkpoint(checkpoint: str | os.PathLike[str], *, mmap: bool = False) -> dict[str, Any]:
    """The contents of a checkpoint written by ``ontrack train``: the one place that opens one.

    The file is unpickled (``weights_only=False``, as Lightning does): load only checkpoints you
    trust.

    Args:
        checkpoint: the ``.ckpt`` file.
        mmap: map the tensors instead of reading them (for reading a few fields of a large file).

    Returns:
        The checkpoint's dict (``state_dict``, ``hyper_parameters``, ``global_step``, ...).

    Raises:
        FileNotFoundError: if the file does not exist.
        CheckpointError: if it cannot be read (not a checkpoint, truncated, from another
            program) or holds no ``state_dict``; one line naming the file.
    """
    import torch

    path = Path(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False, mmap=mmap)
    except (
        pickle.UnpicklingError,
        zipfile.BadZipFile,
        EOFError,
        RuntimeError,
        ValueError,
        AttributeError,
        ImportError,
        OSError,
    ) as exc:
        reason = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
        raise CheckpointError(
            f"checkpoint {path}: not a readable checkpoint of ontrack train (truncated, or "
            f"another kind of file): {type(exc).__name__}: {reason}"
        ) from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise CheckpointError(
            f"checkpoint {path}: not a checkpoint of ontrack train (no state_dict in it)"
        )
    return ckpt


@dataclass(frozen=True)
class CheckpointModel:
    """The model of a checkpoint and the sample settings it was trained on.

    Attributes:
        name: registry name (:data:`ontrack.models.registry.MODELS`).
        preset: size preset.
        kwargs: constructor arguments over the preset (``future_steps`` included).
        sample: the sample settings of the training samples.
        future_steps: ``T`` of the built model (None: not recorded, a legacy checkpoint).
        num_modes: ``M`` of the built model (None: not recorded).
        legacy: read from the run configuration of a checkpoint without a description.
    """

    name: str
    preset: str
    kwargs: dict[str, Any]
    sample: SampleConfig
    future_steps: int | None = None
    num_modes: int | None = None
    legacy: bool = field(default=False, compare=False)

    @classmethod
    def of(
        cls, name: str, preset: str, kwargs: Mapping[str, Any], model: TrajectoryModel,
        sample: SampleConfig,
    ) -> CheckpointModel:  # fmt: skip
        """The description of ``model``, built by ``build_model(name, preset, **kwargs)``."""
        return cls(
            name, preset, dict(kwargs), sample, int(model.future_steps), int(model.num_modes)
        )

    def to_dict(self) -> dict[str, Any]:
        """The plain form stored in a checkpoint's hyper-parameters."""
        return {
            "format_version": DESCRIPTION_VERSION,
            "model": {"name": self.name, "preset": self.preset, "kwargs": dict(self.kwargs)},
            "future_steps": self.future_steps,
            "num_modes": self.num_modes,
            "sample": self.sample.to_dict(),
        }

    def build(self, source: str = "checkpoint") -> TrajectoryModel:
        """A freshly initialised model of this description (in training mode).

        Raises:
            ValueError: the registry cannot build it, or the built model's ``future_steps`` /
                ``num_modes`` differ from the recorded ones (naming ``source`` and the field).
        """
        from ontrack.models.registry import build_model

        try:
            model = build_model(self.name, self.preset, **self.kwargs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: {DESCRIPTION_KEY}.model: {exc}") from exc
        for name in ("future_steps", "num_modes"):
            recorded, built = getattr(self, name), int(getattr(model, name))
            if recorded is not None and recorded != built:
                raise ValueError(
                    f"{source}: {DESCRIPTION_KEY}.{name}: the checkpoint records {recorded}, "
                    f"its model settings build {built}"
                )
        return model

    @classmethod
    def from_hparams(cls, hparams: Mapping[str, Any], source: str) -> CheckpointModel:
        """The description in a checkpoint's hyper-parameters (or its legacy equivalent).

        Args:
            hparams: the checkpoint's ``hyper_parameters``.
            source: the checkpoint, as messages name it.

        Raises:
            ValueError: neither a description nor a model configuration, or a malformed one
                (the message names the key and what was expected).
        """
        described = hparams.get(DESCRIPTION_KEY)
        if described is not None:
            return cls._from_description(described, source)
        return cls._from_run_config(hparams, source)

    @classmethod
    def _from_description(cls, value: Any, source: str) -> CheckpointModel:
        key = DESCRIPTION_KEY
        if not isinstance(value, Mapping):
            raise ValueError(f"{source}: {key}: expected a mapping, got {type(value).__name__}")
        version = value.get("format_version")
        if version != DESCRIPTION_VERSION:
            raise ValueError(
                f"{source}: {key}.format_version: {version!r}, this ontrack reads "
                f"{DESCRIPTION_VERSION} (a checkpoint of a newer ontrack?)"
            )
        name, preset, kwargs = _model_fields(value.get("model"), f"{key}.model", source)
        counts: dict[str, int] = {}
        for count in ("future_steps", "num_modes"):
            n = value.get(count)
            if not isinstance(n, int) or isinstance(n, bool) or n < 1:
                raise ValueError(f"{source}: {key}.{count}: expected an integer >= 1, got {n!r}")
            counts[count] = n
        sample = _sample_config(value.get("sample"), f"{key}.sample", source)
        return cls(name, preset, kwargs, sample, counts["future_steps"], counts["num_modes"])

    @classmethod
    def _from_run_config(cls, hparams: Mapping[str, Any], source: str) -> CheckpointModel:
        from ontrack.training.schema import model_with_data_horizon
        from ontrack.training.settings import ConfigError, DataSettings, ModelSettings

        if not isinstance(hparams.get("model"), Mapping):
            raise ValueError(
                f"{source}: no {DESCRIPTION_KEY} and no model configuration in its "
                "hyper-parameters (was it written by ontrack train?)"
            )
        name, preset, kwargs = _model_fields(hparams["model"], "model", source)
        data = hparams.get("data") or {}
        given = data.get("sample") if isinstance(data, Mapping) else None
        sample = dict(given) if isinstance(given, Mapping) else {}
        try:
            model = model_with_data_horizon(
                ModelSettings(name, preset, kwargs), DataSettings(sample=sample)
            )
        except ConfigError as exc:
            raise ValueError(f"{source}: {exc}") from exc
        horizon = model.kwargs.get("future_steps")
        if horizon is not None:
            sample.setdefault("future_steps", horizon)
        # Neither side records a horizon: the model's default one is the samples' default.
        config = _sample_config(sample, "data.sample", source)
        return cls(model.name, model.preset, dict(model.kwargs), config, legacy=True)


def _model_fields(value: Any, key: str, source: str) -> tuple[str, str, dict[str, Any]]:
    if not isinstance(value, Mapping) or not isinstance(value.get("name"), str):
        raise ValueError(f"{source}: {key}.name: expected a model name, got {value!r}")
    preset = value.get("preset", "paper")
    if not isinstance(preset, str):
        raise ValueError(f"{source}: {key}.preset: expected a preset name, got {preset!r}")
    kwargs = value.get("kwargs") or {}
    if not isinstance(kwargs, Mapping):
        raise ValueError(f"{source}: {key}.kwargs: expected a mapping, got {kwargs!r}")
    return str(value["name"]), preset, {str(k): v for k, v in kwargs.items()}


def _sample_config(value: Any, key: str, source: str) -> SampleConfig:
    if not isinstance(value, Mapping):
        raise ValueError(f"{source}: {key}: expected the sample settings, got {value!r}")
    known = {f.name for f in fields(SampleConfig)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"{source}: {key}.{unknown[0]}: not a sample setting of this ontrack")
    try:
        return SampleConfig(**dict(value))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {key}: {exc}") from exc


def sample_differences(expected: SampleConfig, other: SampleConfig) -> list[str]:
    """``name: expected != other`` for every field where two sample settings differ."""
    a, b = asdict(expected), asdict(other)
    return [f"{name} {a[name]!r} != {b[name]!r}" for name in a if a[name] != b[name]]
