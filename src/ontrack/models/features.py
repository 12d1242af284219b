"""Input featurisation shared by the models.

Models build their inputs from the raw fields of an :class:`~ontrack.data.batch.AgentBatch`
(agent frame, metres, radians, m/s). Features of padded entries are exactly zero and every
feature tensor comes with its validity mask, so downstream masked attention makes the models
invariant to padding.

Agent features per step (:data:`AGENT_FEATURE_DIM` = 15), in order:
``x, y`` (scaled by ``1 / position_scale``), ``sin(heading), cos(heading)``, ``vx, vy`` (scaled
by ``1 / velocity_scale``), ``ax, ay`` (finite difference of velocity over ``dt``, scaled by
``1 / acceleration_scale``; zero where the previous step is invalid), ``length, width`` (scaled
by ``1 / size_scale``), one-hot type over :data:`~ontrack.data.scene.OBJECT_TYPES` (4), validity.

Polyline features per point (:data:`POLYLINE_FEATURE_DIM` = 11), in order:
``x, y`` (scaled by ``1 / position_scale``), unit direction ``dx, dy``, one-hot type over
:data:`~ontrack.data.batch.POLYLINE_TYPES` (6), validity.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from ontrack.data.batch import POLYLINE_TYPES, AgentBatch
from ontrack.data.scene import OBJECT_TYPES

#: Width of the per-step agent feature vector.
AGENT_FEATURE_DIM = 2 + 2 + 2 + 2 + 2 + len(OBJECT_TYPES) + 1
#: Width of the per-point polyline feature vector.
POLYLINE_FEATURE_DIM = 2 + 2 + len(POLYLINE_TYPES) + 1


@dataclass(frozen=True)
class FeatureScales:
    """Normalisation constants of the input features (features are divided by them).

    Attributes:
        position: metres.
        velocity: m/s.
        acceleration: m/s^2.
        size: metres.
        dt: seconds between history steps (for the acceleration finite difference).
    """

    position: float = 20.0
    velocity: float = 10.0
    acceleration: float = 5.0
    size: float = 5.0
    dt: float = 0.1


def _one_hot(ids: Tensor, num_classes: int, dtype: torch.dtype) -> Tensor:
    # Out-of-range ids (should not occur) map to the last class ("OTHER") rather than failing.
    return F.one_hot(ids.clamp(0, num_classes - 1), num_classes).to(dtype)


def agent_features(batch: AgentBatch, scales: FeatureScales | None = None) -> tuple[Tensor, Tensor]:
    """Per-step agent features.

    Args:
        batch: the batch (``agent_*`` fields, ``(B, N, H, ...)``).
        scales: normalisation constants; defaults to :class:`FeatureScales`.

    Returns:
        ``(features (B, N, H, AGENT_FEATURE_DIM), valid (B, N, H) bool)``; features are zero where
        ``valid`` is ``False``.
    """
    s = scales or FeatureScales()
    valid = batch.agent_valid
    dtype = batch.agent_position.dtype
    vel = batch.agent_velocity
    acc = torch.zeros_like(vel)
    if vel.shape[2] > 1:
        both = (valid[:, :, 1:] & valid[:, :, :-1])[..., None]
        diff = (vel[:, :, 1:] - vel[:, :, :-1]) / s.dt
        acc[:, :, 1:] = torch.where(both, diff, torch.zeros_like(diff))
    heading = batch.agent_heading
    steps = valid.shape[2]
    size = batch.agent_size[:, :, None, :].expand(-1, -1, steps, -1)
    kind = _one_hot(batch.agent_type, len(OBJECT_TYPES), dtype)[:, :, None, :]
    features = torch.cat(
        [
            batch.agent_position / s.position,
            torch.sin(heading)[..., None],
            torch.cos(heading)[..., None],
            vel / s.velocity,
            acc / s.acceleration,
            size / s.size,
            kind.expand(-1, -1, steps, -1),
            torch.ones_like(heading)[..., None],
        ],
        dim=-1,
    )
    features = torch.where(valid[..., None], features, torch.zeros_like(features))
    return features, valid


def polyline_features(
    batch: AgentBatch, scales: FeatureScales | None = None
) -> tuple[Tensor, Tensor]:
    """Per-point map polyline features.

    Args:
        batch: the batch (``polyline_*`` fields, ``(B, L, S, ...)``).
        scales: normalisation constants; defaults to :class:`FeatureScales`.

    Returns:
        ``(features (B, L, S, POLYLINE_FEATURE_DIM), valid (B, L, S) bool)``; features are zero
        where ``valid`` is ``False``.
    """
    s = scales or FeatureScales()
    valid = batch.polyline_valid
    pos = batch.polyline_position
    points = valid.shape[2]
    kind = _one_hot(batch.polyline_type, len(POLYLINE_TYPES), pos.dtype)[:, :, None, :]
    features = torch.cat(
        [
            pos / s.position,
            batch.polyline_direction,
            kind.expand(-1, -1, points, -1),
            torch.ones_like(pos[..., :1]),
        ],
        dim=-1,
    )
    features = torch.where(valid[..., None], features, torch.zeros_like(features))
    return features, valid
