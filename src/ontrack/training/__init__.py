"""Training: a LightningModule adding the auxiliary losses to any model, configs, commands.

Lightning and Hydra are the ``train`` extra (``pip install ontrack[train]``).
"""

from ontrack.training.coverage import ManeuverCoverage, maneuver_hits
from ontrack.training.module import TrajectoryLightningModule, load_model_weights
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
    parse_settings,
)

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
