"""Model registry: build a model by name, optionally from a size preset."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

from ontrack.models.autobots import AutoBotsEgo
from ontrack.models.base import TrajectoryModel
from ontrack.models.wayformer import Wayformer

#: Model constructors by registry name.
MODELS: Mapping[str, Callable[..., TrajectoryModel]] = MappingProxyType(
    {"autobots": AutoBotsEgo, "wayformer": Wayformer}
)

#: Size presets per model. ``"paper"`` is the constructor defaults (the papers' baseline
#: sizes); ``"tiny"`` is small enough to train in seconds on a CPU (tests, smoke runs).
PRESETS: Mapping[str, Mapping[str, Mapping[str, Any]]] = MappingProxyType(
    {
        "autobots": MappingProxyType(
            {
                "paper": MappingProxyType({}),
                "tiny": MappingProxyType(
                    {
                        "d_model": 32,
                        "num_heads": 4,
                        "d_ff": 64,
                        "map_hidden": 32,
                        "encoder_layers": 1,
                        "decoder_layers": 1,
                        "dropout": 0.0,
                    }
                ),
            }
        ),
        "wayformer": MappingProxyType(
            {
                "paper": MappingProxyType({}),
                "tiny": MappingProxyType(
                    {
                        "d_model": 32,
                        "num_heads": 4,
                        "d_ff": 64,
                        "map_hidden": 32,
                        "num_latents": 16,
                        "encoder_layers": 1,
                        "decoder_layers": 2,
                        "dropout": 0.0,
                    }
                ),
            }
        ),
    }
)


def build_model(name: str, preset: str = "paper", **cfg: Any) -> TrajectoryModel:
    """Build a registered model.

    Args:
        name: ``"autobots"`` or ``"wayformer"`` (case-insensitive).
        preset: size preset, ``"paper"`` (default) or ``"tiny"``; ``cfg`` overrides it.
        **cfg: constructor keyword arguments (``num_modes``, ``future_steps``, ``d_model``, ...).

    Returns:
        The model (in training mode, freshly initialised).

    Raises:
        ValueError: for an unknown name or preset, listing the known ones.
        TypeError: for a keyword the model's constructor does not take.
    """
    key = name.lower()
    if key not in MODELS:
        raise ValueError(f"unknown model {name!r}; known models: {', '.join(sorted(MODELS))}")
    presets = PRESETS[key]
    if preset not in presets:
        raise ValueError(
            f"unknown preset {preset!r} for {key}; known presets: {', '.join(sorted(presets))}"
        )
    return MODELS[key](**{**presets[preset], **cfg})
