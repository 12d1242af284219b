from __future__ import annotations

import math
from dataclasses import replace

import torch

from ontrack.data.batch import AgentBatch
from ontrack.models import AutoBotsEgo, ModelOutput, build_model
from ontrack.models.gmm import bivariate_nll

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


def test_loss_parts_by_hand(batch: AgentBatch) -> None:
    model = AutoBotsEgo(num_modes=2, future_steps=FUTURE, d_model=8, num_heads=2, d_ff=8)
    out = _fixed_output(batch, [0.0, 1.0], [0.0, 0.0])
    loss, parts = model.loss(out, batch)
    step0 = math.log(2 * math.pi)  # NLL of an exact hit with unit sigmas
    step1 = step0 + 0.5
    prior = torch.tensor([0.5, 0.5])
    post = (prior.log() - FUTURE * torch.tensor([step0, step1])).softmax(-1)
    nll = float((post * torch.tensor([step0, step1])).sum())
    kl = float((post * (post.log() - prior.log())).sum())
    torch.testing.assert_close(parts["nll"], torch.tensor(nll))
    torch.testing.assert_close(parts["kl"], torch.tensor(kl))
    torch.testing.assert_close(parts["entropy"], torch.tensor(math.log(2)))
    torch.testing.assert_close(parts["ade"], torch.tensor(0.0))
    torch.testing.assert_close(parts["fde"], torch.tensor(0.0))
    torch.testing.assert_close(loss, torch.tensor(nll + kl))


def test_loss_weights(batch: AgentBatch) -> None:
    out = _fixed_output(batch, [0.5, 1.0], [0.3, -0.2])
    kw = {"num_modes": 2, "future_steps": FUTURE, "d_model": 8, "num_heads": 2, "d_ff": 8}
    _, parts = AutoBotsEgo(**kw).loss(out, batch)
    w = {"nll_weight": 2.0, "kl_weight": 3.0, "entropy_weight": 0.5, "ade_weight": 4.0}
    loss, _ = AutoBotsEgo(**kw, **w, fde_weight=5.0).loss(out, batch)
    expected = (
        2 * parts["nll"] + 3 * parts["kl"] - 0.5 * parts["entropy"] + 4 * parts["ade"]
    ) + 5 * parts["fde"]
    torch.testing.assert_close(loss, expected)
    torch.testing.assert_close(parts["ade"], torch.tensor(0.5))


def test_posterior_has_no_gradient(batch: AgentBatch) -> None:
    """The NLL term's gradient w.r.t. the logits is zero: only KL/entropy train the prior."""
    out = _fixed_output(batch, [0.0, 1.0], [0.0, 0.0])
    logits = out.logits.clone().requires_grad_(True)
    model = AutoBotsEgo(
        num_modes=2,
        future_steps=FUTURE,
        d_model=8,
        num_heads=2,
        d_ff=8,
        kl_weight=0.0,
        ade_weight=0.0,
    )
    loss, _ = model.loss(replace(out, logits=logits), batch)
    loss.backward()
    assert logits.grad is not None and torch.all(logits.grad == 0)
    step = bivariate_nll(out.trajectories, out.scale, out.correlation, batch.future[:, None])
    assert step.shape == (batch.batch_size, 2, FUTURE)


def test_overfits_one_batch(batch: AgentBatch) -> None:
    model = build_model("autobots", "tiny", future_steps=FUTURE)
    losses, ade = overfit(model, batch, steps=400)
    assert losses[-1] < 0.2 * losses[0]
    assert sum(losses[-20:]) / 20 < sum(losses[:20]) / 20
    assert ade < 0.5, f"minADE {ade:.3f} m after overfitting"
