"""The synthetic scenes comply with their own maps, measured with the library's losses."""

from __future__ import annotations

import numpy as np
import torch

from ontrack import Centerlines, DrivableArea
from ontrack.data.synthetic import generate_scenes
from ontrack.losses import direction_consistency_loss, offroad_loss


def test_synthetic_vehicles_have_zero_offroad_and_direction_cost() -> None:
    scenes = generate_scenes(40, seed=123)
    rings, lanes, futures, starts = [], [], [], []
    for scene in scenes:
        rings.append(list(scene.map.drivable_rings))
        lanes.append(list(scene.map.centerlines))
        target = int(scene.target_indices[0])
        now = scene.current_index
        assert now is not None
        position = scene.tracks.position[target]
        futures.append(position[now + 1 :])
        starts.append(position[now])
    area = DrivableArea.from_rings(rings, dtype=torch.float64)
    centerlines = Centerlines.from_polylines(lanes, dtype=torch.float64)
    pred = torch.as_tensor(np.stack(futures)).unsqueeze(1)
    start = torch.as_tensor(np.stack(starts))
    offroad = offroad_loss(pred, area, margin=0.5)
    direction = direction_consistency_loss(pred, centerlines, start)
    assert offroad.max().item() == 0.0
    assert direction.max().item() == 0.0
