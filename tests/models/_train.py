"""Overfitting helper shared by the model tests."""

from __future__ import annotations

import math

import torch

from ontrack.data.batch import AgentBatch
from ontrack.models import TrajectoryModel
from ontrack.models.gmm import average_displacement


def min_ade(model: TrajectoryModel, batch: AgentBatch) -> float:
    model.eval()
    with torch.no_grad():
        out = model(batch)
    model.train()
    ade = average_displacement(out.trajectories, batch.future, batch.future_valid)
    return float(ade.min(dim=-1).values.mean())


def overfit(
    model: TrajectoryModel, batch: AgentBatch, steps: int, lr: float = 3e-3
) -> tuple[list[float], float]:
    """Train with Adam + one-cycle schedule and gradient clipping; return losses and minADE.

    Runs single-threaded: these tiny models are dominated by per-op overhead, and one thread is
    several times faster than two when the machine is shared.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _overfit(model, batch, steps, lr)
    finally:
        torch.set_num_threads(threads)


def _overfit(
    model: TrajectoryModel, batch: AgentBatch, steps: int, lr: float
) -> tuple[list[float], float]:
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    losses = []
    for _ in range(steps):
        loss, _parts = model.loss(model(batch), batch)
        assert math.isfinite(float(loss.detach()))
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    for p in model.parameters():
        assert torch.isfinite(p).all()
    return losses, min_ade(model, batch)
