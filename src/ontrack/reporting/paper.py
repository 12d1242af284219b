"""The paper's own numbers (Tables I and II), for side-by-side reports (``--paper``).

Rahimi and Alahi, *A Multi-Loss Strategy for Vehicle Trajectory Prediction*: Table I reports
minADE, minFDE, MR, Offroad, Direction and Diversity (the paper-compatible definitions of
:mod:`ontrack.metrics`: loss values summed over 60 steps, mean over modes) of Wayformer and
AutoBots with each auxiliary loss, on nuScenes and Argoverse 2; Table II the Offroad metric on
original and scene-attacked scenes. The values are transcribed from the paper; nothing here is
measured.
"""

from __future__ import annotations

from typing import Literal

from ontrack.metrics import PAPER_METRICS

__all__ = ["DATASETS", "TABLE1", "TABLE1_METRICS", "TABLE2", "PaperDataset", "baseline_of"]

PaperDataset = Literal["nuscenes", "av2"]

#: Datasets of the paper's tables.
DATASETS: tuple[PaperDataset, ...] = ("nuscenes", "av2")

#: Table I's columns: the registry's metrics of the paper's table, in its order.
TABLE1_METRICS = PAPER_METRICS

_ROWS = (
    "Wayformer",
    "Wayformer + Offroad",
    "Wayformer + Direction",
    "Wayformer + Diversity",
    "Wayformer + All",
    "AutoBots",
    "AutoBots + Offroad",
    "AutoBots + Direction",
    "AutoBots + Diversity",
    "AutoBots + All",
)

_NUSCENES = (
    (1.08, 2.47, 0.42, 2.73, 7.68, 57.0),
    (1.07, 2.54, 0.43, 1.58, 6.46, 70.0),
    (1.13, 2.60, 0.43, 1.56, 5.27, 57.0),
    (1.10, 2.55, 0.46, 2.83, 8.22, 74.0),
    (1.13, 2.61, 0.43, 1.67, 5.47, 67.0),
    (1.27, 2.70, 0.43, 1.93, 5.80, 64.0),
    (1.26, 2.65, 0.41, 1.09, 4.94, 65.0),
    (1.26, 2.64, 0.41, 1.04, 4.21, 67.0),
    (1.27, 2.69, 0.49, 1.81, 5.96, 93.0),
    (1.26, 2.70, 0.43, 1.01, 4.27, 74.0),
)

_AV2 = (
    (0.87, 1.79, 0.30, 0.68, 4.24, 57.0),
    (0.87, 1.78, 0.28, 0.28, 3.65, 60.0),
    (0.87, 1.80, 0.28, 0.34, 1.89, 58.0),
    (0.88, 1.81, 0.31, 0.69, 4.29, 64.0),
    (0.89, 1.85, 0.30, 0.44, 2.54, 63.0),
    (0.92, 1.86, 0.30, 0.30, 3.67, 58.0),
    (0.86, 1.68, 0.25, 0.21, 3.75, 59.0),
    (0.88, 1.73, 0.26, 0.20, 1.70, 60.0),
    (0.87, 1.72, 0.27, 0.31, 3.79, 62.0),
    (0.95, 1.99, 0.33, 0.19, 1.94, 63.0),
)


def _table(values: tuple[tuple[float, ...], ...]) -> dict[str, dict[str, float]]:
    return {
        row: dict(zip(TABLE1_METRICS, v, strict=True)) for row, v in zip(_ROWS, values, strict=True)
    }


#: Table I: dataset -> row name -> metric -> value.
TABLE1: dict[PaperDataset, dict[str, dict[str, float]]] = {
    "nuscenes": _table(_NUSCENES),
    "av2": _table(_AV2),
}

#: Table II (Offroad): dataset -> row name -> (original, attacked).
TABLE2: dict[PaperDataset, dict[str, tuple[float, float]]] = {
    "nuscenes": {
        "AutoBots": (1.93, 4.69),
        "AutoBots + Offroad": (1.09, 3.34),
        "AutoBots + All": (1.01, 3.09),
        "Wayformer": (2.73, 8.89),
        "Wayformer + Offroad": (1.58, 7.41),
        "Wayformer + All": (1.67, 6.93),
    },
    "av2": {
        "AutoBots": (0.30, 1.19),
        "AutoBots + Offroad": (0.21, 1.01),
        "AutoBots + All": (0.19, 0.80),
        "Wayformer": (0.68, 4.16),
        "Wayformer + Offroad": (0.28, 1.69),
        "Wayformer + All": (0.44, 3.53),
    },
}


def baseline_of(row: str) -> str:
    """The paper row a row is compared with: ``"AutoBots + Offroad"`` -> ``"AutoBots"``."""
    return row.split(" + ", 1)[0]
