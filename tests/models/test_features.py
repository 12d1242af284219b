from __future__ import annotations

import torch

from ontrack.data.batch import POLYLINE_TYPES, AgentBatch
from ontrack.data.scene import OBJECT_TYPES
from ontrack.models import (
    AGENT_FEATURE_DIM,
    POLYLINE_FEATURE_DIM,
    FeatureScales,
    agent_features,
    polyline_features,
)
from tests.models.helpers import pad_batch


def test_agent_features_layout(batch: AgentBatch) -> None:
    feats, valid = agent_features(batch)
    b, n, h = batch.agent_valid.shape
    assert feats.shape == (b, n, h, AGENT_FEATURE_DIM) and AGENT_FEATURE_DIM == 15
    assert torch.equal(valid, batch.agent_valid)
    s = FeatureScales()
    v = batch.agent_valid
    torch.testing.assert_close(feats[..., 0:2][v], batch.agent_position[v] / s.position)
    torch.testing.assert_close(feats[..., 2][v], torch.sin(batch.agent_heading)[v])
    torch.testing.assert_close(feats[..., 3][v], torch.cos(batch.agent_heading)[v])
    torch.testing.assert_close(feats[..., 4:6][v], batch.agent_velocity[v] / s.velocity)
    kinds = feats[..., 10 : 10 + len(OBJECT_TYPES)][v]
    assert torch.equal(kinds.argmax(-1), batch.agent_type[:, :, None].expand_as(v)[v])
    assert torch.all(feats[..., -1] == v.float())
    assert torch.all(feats[~v] == 0)


def test_acceleration_is_finite_difference(batch: AgentBatch) -> None:
    feats, _ = agent_features(batch, FeatureScales(acceleration=1.0, dt=0.1))
    v = batch.agent_valid
    both = v[:, :, 1:] & v[:, :, :-1]
    expected = (batch.agent_velocity[:, :, 1:] - batch.agent_velocity[:, :, :-1]) / 0.1
    torch.testing.assert_close(feats[:, :, 1:, 6:8][both], expected[both])
    first = v & ~torch.cat([torch.zeros_like(v[:, :, :1]), v[:, :, :-1]], dim=2)
    assert torch.all(feats[..., 6:8][first] == 0)


def test_polyline_features_layout(batch: AgentBatch) -> None:
    feats, valid = polyline_features(batch)
    assert feats.shape == (*batch.polyline_valid.shape, POLYLINE_FEATURE_DIM)
    assert POLYLINE_FEATURE_DIM == 11
    s = FeatureScales()
    v = valid
    torch.testing.assert_close(feats[..., 0:2][v], batch.polyline_position[v] / s.position)
    torch.testing.assert_close(feats[..., 2:4][v], batch.polyline_direction[v])
    kinds = feats[..., 4 : 4 + len(POLYLINE_TYPES)][v]
    assert torch.equal(kinds.argmax(-1), batch.polyline_type[:, :, None].expand_as(v)[v])
    assert torch.all(feats[~v] == 0)


def test_padding_gives_zero_features(batch: AgentBatch) -> None:
    padded = pad_batch(batch, agents=2, polylines=3, points=2)
    a, av = agent_features(padded)
    p, pv = polyline_features(padded)
    n, ll, s = (
        batch.agent_valid.shape[1],
        batch.polyline_valid.shape[1],
        batch.polyline_valid.shape[2],
    )
    assert torch.all(a[:, n:] == 0) and not av[:, n:].any()
    assert torch.all(p[:, ll:] == 0) and torch.all(p[:, :, s:] == 0) and not pv[:, ll:].any()
    torch.testing.assert_close(a[:, :n], agent_features(batch)[0])
    torch.testing.assert_close(p[:, :ll, :s], polyline_features(batch)[0])
