"""The offline quick start: map-compliance metrics and loss-driven refinement on synthetic scenes.

No download, no model: a constant-speed predictor with six yaw-rate hypotheses produces
``(B, 6, 60, 2)`` predictions on synthetic intersections and roads; the library scores them, then
refines them by gradient descent on the auxiliary losses (anchored to the initial guess) to show
that the losses are differentiable and pull every mode back onto the road and into the traffic
direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ontrack.data.scene import Scene
from ontrack.data.synthetic import generate_scenes
from ontrack.losses import AuxiliaryLoss, LossWeights
from ontrack.maps import Centerlines, DrivableArea
from ontrack.metrics import TrajectoryMetrics

DEMO_METRICS = (
    "min_ade",
    "min_fde",
    "miss_rate",
    "offroad",
    "direction",
    "diversity",
    "offroad_mode_rate",
    "wrong_direction_rate",
)


@dataclass(frozen=True)
class DemoBatch:
    """Agent-centric batch built from synthetic scenes."""

    pred: Tensor
    gt: Tensor
    area: DrivableArea
    centerlines: Centerlines
    start: Tensor


def build_batch(scenes: list[Scene], future: int = 60, dt: float = 0.1) -> DemoBatch:
    """Maps in the target's frame and constant-speed predictions with six yaw rates."""
    origins, yaws, speeds, gts = [], [], [], []
    for scene in scenes:
        target = int(scene.target_indices[0])
        now = scene.current_index if scene.current_index is not None else 0
        tracks = scene.tracks
        origins.append(tracks.position[target, now])
        yaws.append(tracks.heading[target, now])
        speeds.append(float(np.linalg.norm(tracks.velocity[target, now])))
        gts.append(tracks.position[target, now + 1 : now + 1 + future])
    origin = torch.as_tensor(np.stack(origins), dtype=torch.float32)
    yaw = torch.as_tensor(np.array(yaws), dtype=torch.float32)
    area = DrivableArea.from_rings([list(s.map.drivable_rings) for s in scenes])
    lanes = Centerlines.from_polylines([list(s.map.centerlines) for s in scenes])
    area = area.to_agent_frame(origin, yaw)
    lanes = lanes.to_agent_frame(origin, yaw)
    c, s = torch.cos(yaw), torch.sin(yaw)
    rotation = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)
    gt_world = torch.as_tensor(np.stack(gts), dtype=torch.float32)
    gt = (gt_world - origin.unsqueeze(1)) @ rotation.transpose(1, 2)

    rates = torch.tensor([-0.35, -0.15, -0.05, 0.0, 0.15, 0.35])
    t = torch.arange(1, future + 1, dtype=torch.float32) * dt
    speed = torch.as_tensor(speeds, dtype=torch.float32).view(-1, 1, 1)
    heading = rates.view(1, -1, 1) * t.view(1, 1, -1)
    step = speed * dt
    pred = torch.stack(
        [torch.cumsum(step * torch.cos(heading), -1), torch.cumsum(step * torch.sin(heading), -1)],
        -1,
    )
    return DemoBatch(pred, gt, area, lanes, torch.zeros(len(scenes), 2))


def score(batch: DemoBatch, pred: Tensor) -> dict[str, float]:
    """The demo metrics of ``pred`` on ``batch``."""
    metrics = TrajectoryMetrics(DEMO_METRICS)
    metrics.update(
        pred, gt=batch.gt, area=batch.area, centerlines=batch.centerlines, start=batch.start
    )
    return {k: float(v) for k, v in metrics.compute().items()}


def refine(batch: DemoBatch, steps: int = 60, lr: float = 0.2) -> Tensor:
    """Gradient descent on offroad + direction losses, anchored to the initial predictions."""
    pred = batch.pred.clone().requires_grad_(True)
    objective = AuxiliaryLoss(LossWeights(offroad=1.0, direction=1.0))
    optimiser = torch.optim.Adam([pred], lr=lr)
    for _ in range(steps):
        optimiser.zero_grad()
        out = objective(pred, area=batch.area, centerlines=batch.centerlines, start=batch.start)
        anchor = (pred - batch.pred).square().sum(-1).mean()
        (out.total + 0.1 * anchor).backward()
        optimiser.step()
    return pred.detach()


def run_demo(num_scenes: int = 32, seed: int = 0, steps: int = 40) -> dict[str, dict[str, float]]:
    """Run the quick start and return ``{"initial": metrics, "refined": metrics}``."""
    scenes = generate_scenes(num_scenes, seed=seed)
    batch = build_batch(scenes)
    before = score(batch, batch.pred)
    after = score(batch, refine(batch, steps))
    return {"initial": before, "refined": after}
