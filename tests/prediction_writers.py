"""Prediction files an outside user would write: constant-velocity modes from the export.

The predictions are written the way an outside user would: from the exported Parquet (world
coordinates) only, with pyarrow / json, never from ontrack's sample objects.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

#: (speed factor, heading offset in radians, probability) of the six constant-velocity modes.
MODES = (
    (1.0, 0.0, 0.3),
    (0.7, 0.0, 0.15),
    (1.3, 0.0, 0.15),
    (1.0, 0.12, 0.15),
    (1.0, -0.12, 0.15),
    (0.0, 0.0, 0.1),
)


def constant_velocity(export: pa.Table, steps: int = 60, dt: float = 0.1) -> np.ndarray:
    """``(N, 6, steps, 2)`` world-frame predictions over 6 s from the last two history steps."""
    hx = export.column("history_x").to_pylist()
    hy = export.column("history_y").to_pylist()
    hv = export.column("history_valid").to_pylist()
    yaw = export.column("yaw").to_numpy()
    horizon = 6.0
    t = np.arange(1, steps + 1) * (horizon / steps)
    out = np.zeros((export.num_rows, len(MODES), steps, 2))
    for i in range(export.num_rows):
        x, y, v = np.asarray(hx[i]), np.asarray(hy[i]), np.asarray(hv[i])
        last_two = bool(v[-1] and v[-2])
        vel = np.array([x[-1] - x[-2], y[-1] - y[-2]]) / dt if last_two else np.zeros(2)
        speed = float(np.hypot(*vel))
        heading = float(np.arctan2(vel[1], vel[0])) if speed > 0.2 else float(yaw[i])
        for m, (factor, offset, _) in enumerate(MODES):
            d = np.array([np.cos(heading + offset), np.sin(heading + offset)])
            out[i, m] = np.array([x[-1], y[-1]]) + factor * speed * t[:, None] * d
    return out


def probabilities() -> np.ndarray:
    return np.array([p for _, _, p in MODES])


def write_av2(export: pa.Table, pred: np.ndarray, path: Path, *, sample_id: bool = True) -> Path:
    """The Argoverse 2 submission Parquet (one row per mode) of ``pred``."""
    rows: dict[str, list] = {
        "scenario_id": [],
        "track_id": [],
        "probability": [],
        "predicted_trajectory_x": [],
        "predicted_trajectory_y": [],
    }
    if sample_id:
        rows["sample_id"] = []
    prob = probabilities()
    scen = export.column("scenario_id").to_pylist()
    track = export.column("track_id").to_pylist()
    sid = export.column("sample_id").to_pylist()
    for i in range(export.num_rows):
        for m in range(pred.shape[1]):
            rows["scenario_id"].append(scen[i])
            rows["track_id"].append(track[i])
            rows["probability"].append(float(prob[m]))
            rows["predicted_trajectory_x"].append(pred[i, m, :, 0].tolist())
            rows["predicted_trajectory_y"].append(pred[i, m, :, 1].tolist())
            if sample_id:
                rows["sample_id"].append(sid[i])
    pq.write_table(pa.table(rows), path)
    return path


def write_nuscenes(export: pa.Table, pred: np.ndarray, path: Path) -> Path:
    """The nuScenes prediction-challenge JSON: instance and sample tokens from the scenario id."""
    prob = probabilities().tolist()
    entries = []
    for i, scen in enumerate(export.column("scenario_id").to_pylist()):
        _, instance, sample = scen.split("_")
        entries.append(
            {
                "instance": instance,
                "sample": sample,
                "prediction": pred[i].tolist(),
                "probabilities": prob,
            }
        )
    path.write_text(json.dumps(entries))
    return path
