"""Trajectory prediction models behind one output contract.

Every model is a :class:`TrajectoryModel`: ``model(batch: AgentBatch) -> ModelOutput`` with
``(B, M, T, 2)`` mean trajectories in the agent frame, per-step bivariate Gaussian scales and
correlations, and mode logits / probabilities; ``model.loss(output, batch)`` is the model's own
objective. Build one by name with :func:`build_model`.
"""

from ontrack.models.autobots import AutoBotsEgo
from ontrack.models.base import ModelOutput, TrajectoryModel
from ontrack.models.features import (
    AGENT_FEATURE_DIM,
    POLYLINE_FEATURE_DIM,
    FeatureScales,
    agent_features,
    polyline_features,
)
from ontrack.models.registry import MODELS, PRESETS, build_model
from ontrack.models.wayformer import Wayformer

__all__ = [
    "AGENT_FEATURE_DIM",
    "MODELS",
    "POLYLINE_FEATURE_DIM",
    "PRESETS",
    "AutoBotsEgo",
    "FeatureScales",
    "ModelOutput",
    "TrajectoryModel",
    "Wayformer",
    "agent_features",
    "build_model",
    "polyline_features",
]
