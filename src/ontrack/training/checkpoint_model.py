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

:class:`Checkpoint` is a checkpoint read once (one unpickling): its model with the trained
weights, the run configuration, the sample settings and the run's training split; evaluation
and benchmarks read checkpoints through it.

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
from ontrack.data.split import RunSplit
from ontrack.models.base import TrajectoryModel

__all__ = [
    "ADDED_HPARAMS",
    "DESCRIPTION_KEY",
    "DESCRIPTION_VERSION",
    "Checkpoint",
    "CheckpointError",
    "CheckpointModel",
    "load_model_weights",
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


#: Keys the training module adds to the run configuration it saves as hyper-parameters (resolved
#: settings, for the record); a run configuration read back from a checkpoint leaves them out.
ADDED_HPARAMS = ("aux_settings", "optim_settings")


def load_model_weights(
    model: TrajectoryModel, checkpoint: str | Path, contents: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Load only the model weights of a Lightning checkpoint written by this module.

    Args:
        model: the model to initialise (same architecture as the checkpoint's).
        checkpoint: path of a ``.ckpt`` file.
        contents: the file already read
            (:func:`read_checkpoint`), so that it is not
            unpickled again.

    Returns:
        The checkpoint's hyper-parameters (the configuration it was trained with).

    The file is unpickled (``weights_only=False``, as Lightning does): load only checkpoints you
    trust.

    Raises:
        FileNotFoundError: if the file does not exist.
        CheckpointError: (a ``ValueError``) if it is not a readable checkpoint.
        ValueError: if the checkpoint's model weights do not fit ``model``.
    """
    path = Path(checkpoint)
    if contents is None:
        contents = read_checkpoint(path)
    ckpt = contents
    state = ckpt.get("state_dict", {})
    weights = {k.removeprefix("model."): v for k, v in state.items() if k.startswith("model.")}
    if not weights:
        raise ValueError(f"checkpoint {path} holds no model weights (no 'model.*' entries)")
    result = model.load_state_dict(weights, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(
            f"checkpoint {path} does not fit the model: missing {result.missing_keys[:5]}, "
            f"unexpected {result.unexpected_keys[:5]} (was it trained with another model config?)"
        )
    hparams: dict[str, Any] = dict(ckpt.get("hyper_parameters", {}))
    return hparams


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


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A checkpoint of ``ontrack train`` read once: its model, settings, samples and split.

    Attributes:
        source: the checkpoint as it was named (evaluation records it so).
        path: the file.
        model: the model rebuilt from its :class:`CheckpointModel`, with the trained weights,
            in eval mode.
        description: how the model is built and the sample settings it was trained on.
        hyper_parameters: the run configuration as the checkpoint saved it.
        split: how the run split its recordings (None when the checkpoint holds no data
            configuration).
    """

    source: str
    path: Path
    model: TrajectoryModel
    description: CheckpointModel
    hyper_parameters: Mapping[str, Any]
    split: RunSplit | None

    @classmethod
    def load(cls, checkpoint: str | os.PathLike[str]) -> Checkpoint:
        """Read a checkpoint (one :func:`read_checkpoint`) and rebuild its model.

        The file is unpickled: load only checkpoints you trust.

        Raises:
            FileNotFoundError: if the file does not exist.
            CheckpointError: (a ``ValueError``) if it is not a readable checkpoint.
            ValueError: if it describes no model (or a malformed one), its weights do not fit,
                or its samples' horizon is not its model's (naming the file and the field).
        """
        path = Path(checkpoint)
        contents = read_checkpoint(path)
        hparams = dict(contents.get("hyper_parameters", {}))
        description = CheckpointModel.from_hparams(hparams, str(path))
        model = description.build(str(path))
        load_model_weights(model, path, contents)
        model.eval()
        if description.sample.future_steps != model.future_steps:
            raise ValueError(
                f"{path}: its samples have {description.sample.future_steps} future steps, its "
                f"model predicts {model.future_steps}"
            )
        data = hparams.get("data")
        split = RunSplit.from_checkpoint(contents) if isinstance(data, Mapping) else None
        return cls(str(checkpoint), path, model, description, hparams, split)

    @property
    def sample(self) -> SampleConfig:
        """The sample settings the model was trained on (its inputs' sizes, its horizon)."""
        return self.description.sample

    @property
    def model_name(self) -> str | None:
        """The run configuration's model name (None when it has none)."""
        model = self.hyper_parameters.get("model")
        name = model.get("name") if isinstance(model, Mapping) else None
        return None if name is None else str(name)

    @property
    def run_config(self) -> dict[str, Any]:
        """The run configuration as it was given (what the module added when saving it left out).

        The module saves its resolved settings and the model's description next to the run
        configuration; ``parse_settings`` reads the configuration without them.
        """
        added = (*ADDED_HPARAMS, DESCRIPTION_KEY)
        return {k: v for k, v in self.hyper_parameters.items() if k not in added}
