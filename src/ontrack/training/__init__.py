"""Training: a LightningModule adding the auxiliary losses to any model, configs, commands.

Lightning and Hydra are the ``train`` extra (``pip install "ontrack[train]"``). The names below
are loaded on first use, so that :mod:`ontrack.cli.train` (the ``train`` / ``finetune``
parsers) imports on the base install.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ontrack._lazy import lazy_attributes

if TYPE_CHECKING:
    from ontrack.training.coverage import ManeuverCoverage, maneuver_hits
    from ontrack.training.module import TrajectoryLightningModule, load_model_weights
    from ontrack.training.schema import parse_settings
    from ontrack.training.settings import (
        AuxSettings,
        ConfigError,
        DataSettings,
        EvalSettings,
        FinetuneSettings,
        ModelSettings,
        OptimSettings,
        RunSettings,
        TrainerSettings,
    )

_LAZY = {
    "ManeuverCoverage": "ontrack.training.coverage",
    "maneuver_hits": "ontrack.training.coverage",
    "TrajectoryLightningModule": "ontrack.training.module",
    "load_model_weights": "ontrack.training.module",
    **{
        name: "ontrack.training.settings"
        for name in (
            "AuxSettings",
            "ConfigError",
            "DataSettings",
            "EvalSettings",
            "FinetuneSettings",
            "ModelSettings",
            "OptimSettings",
            "RunSettings",
            "TrainerSettings",
        )
    },
    "parse_settings": "ontrack.training.schema",
}

__all__ = [
    "AuxSettings",
    "ConfigError",
    "DataSettings",
    "EvalSettings",
    "FinetuneSettings",
    "ManeuverCoverage",
    "ModelSettings",
    "OptimSettings",
    "RunSettings",
    "TrainerSettings",
    "TrajectoryLightningModule",
    "load_model_weights",
    "maneuver_hits",
    "parse_settings",
]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)
