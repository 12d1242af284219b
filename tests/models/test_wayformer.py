from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.nn.functional as F

from ontrack.data.batch import AgentBatch
from ontrack.models import ModelOutput, Wayformer, build_model

from ._train import overfit
from .conftest import FUTURE


def _fixed_output(batch: AgentBatch, offsets: list[float], logits: list[float]) -> ModelOutput:
    b, m = batch.batch_size, len(offsets)
    traj = batch.future[:, None].repeat(1, m, 1, 1)
    traj[..., 1] += torch.tensor(offsets)[None, :, None]
    lg = torch.tensor(logits).expand(b, m)
    return ModelOutput(
        trajectories=traj,
        scale=torch.ones(b, m, FUTURE, 2),
        correlation=torch.zeros(b, m, FUTURE),
        logits=lg,
        probabilities=lg.softmax(-1),
    )


def _small(**kw: float) -> Wayformer:
    return Wayformer(
        num_modes=3, future_steps=FUTURE, d_model=8, num_heads=2, d_ff=8, num_latents=4, **kw
    )


def test_loss_parts_by_hand(batch: AgentBatch) -> None:
    out = _fixed_output(batch, [2.0, 0.5, -1.0], [0.1, 0.2, 0.3])
    loss, parts = _small().loss(out, batch)
    nll = math.log(2 * math.pi) + 0.5 * 0.5**2
    ce = F.cross_entropy(torch.tensor([[0.1, 0.2, 0.3]]), torch.tensor([1]))
    torch.testing.assert_close(parts["nll"], torch.tensor(nll))
    torch.testing.assert_close(parts["ce"], ce)
    torch.testing.assert_close(parts["ade"], torch.tensor(0.5))
    torch.testing.assert_close(loss, torch.tensor(nll) + ce)
    loss_w, _ = _small(nll_weight=2.0, ce_weight=3.0, ade_weight=4.0).loss(out, batch)
    torch.testing.assert_close(loss_w, 2 * parts["nll"] + 3 * parts["ce"] + 4 * parts["ade"])


def test_only_nearest_mode_gets_regression_gradient(batch: AgentBatch) -> None:
    out = _fixed_output(batch, [2.0, 0.5, -1.0], [0.0, 0.0, 0.0])
    traj = out.trajectories.clone().requires_grad_(True)
    loss, _ = _small(ce_weight=0.0).loss(replace(out, trajectories=traj), batch)
    loss.backward()
    assert traj.grad is not None
    assert torch.all(traj.grad[:, [0, 2]] == 0) and torch.any(traj.grad[:, 1] != 0)


def test_predicted_correlation_option(batch: AgentBatch) -> None:
    model = build_model("wayformer", "tiny", future_steps=FUTURE, predict_correlation=True)
    rho = model(batch).correlation
    assert torch.any(rho != 0) and torch.all(rho.abs() < 1)
    assert torch.all(build_model("wayformer", "tiny", future_steps=FUTURE)(batch).correlation == 0)


def test_overfits_one_batch(batch: AgentBatch) -> None:
    model = build_model("wayformer", "tiny", future_steps=FUTURE)
    losses, ade = overfit(model, batch, steps=500)
    assert losses[-1] < losses[0] - 5.0
    assert sum(losses[-20:]) / 20 < sum(losses[:20]) / 20
    assert ade < 0.5, f"minADE {ade:.3f} m after overfitting"
