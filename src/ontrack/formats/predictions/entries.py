"""What a prediction file is read into: one validated entry per key, whatever the format.

Every format (:class:`~ontrack.formats.predictions.av2.Av2Submission`,
:class:`~ontrack.formats.predictions.nuscenes.NuScenesPredictions`) validates into a
:class:`PredictionFile` of :class:`PredictionEntry`: world coordinates (metres), at most
:data:`MAX_MODES` distinct modes per key in the canonical order (probability descending, ties by
the trajectories compared point by point), probabilities summing to 1. A key is
``("sample_id", id)``, ``("scenario_track", (scenario_id, track_id))`` or
``("instance_sample", (instance, sample))``; the keys of a sample are
:func:`~ontrack.formats.predictions.matching.sample_keys`.

:class:`SampleModes` is the other reading of an evaluation directory's predictions: the modes
of one sample in the order of the file (the model's), not checked beyond their shapes.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_MODES", "PredictionEntry", "PredictionFile", "PredictionFormat", "SampleModes"]

#: The formats a prediction file may have (``summary["settings"]["predictions_format"]``).
PredictionFormat = Literal["av2-parquet", "nuscenes-json"]

#: Most distinct modes one key may have; a key with more is counted (``too many modes``) and
#: left out. Benchmarks score 6 (Argoverse 2, Waymo) to 25 (nuScenes); 100 leaves room for
#: models scored before their mode selection (MTR's 64 queries) while a key's memory stays
#: small (the scoring memory is bounded whatever the mode count, see
#: :func:`ontrack.losses.diversity.pairwise_mode_distance`).
MAX_MODES = 100

#: The trajectory's column (Parquet) or field (JSON) of each format, for messages.
TRAJECTORY_FIELDS: dict[PredictionFormat, str] = {
    "av2-parquet": "predicted_trajectory_x/y",
    "nuscenes-json": "prediction",
}


@dataclass(frozen=True)
class PredictionEntry:
    """The predictions of one key.

    Attributes:
        key: ``("sample_id", id)``, ``("scenario_track", (scenario_id, track_id))`` or
            ``("instance_sample", (instance, sample))``.
        label: the key as written in messages.
        where: the rows (Parquet) or entry (JSON) of the key, for messages.
        trajectories: ``(M, T, 2)`` float64 world coordinates, ``M <= MAX_MODES`` distinct
            modes in the canonical order (probability descending, ties by the trajectories).
        probabilities: ``(M,)`` float64, summing to 1.
    """

    key: tuple[str, Hashable]
    label: str
    where: str
    trajectories: NDArray[np.float64]
    probabilities: NDArray[np.float64]


@dataclass
class PredictionFile:
    """A prediction file read into entries.

    Attributes:
        path: the file.
        format: ``"av2-parquet"`` or ``"nuscenes-json"``.
        entries: one per valid key, in the order of the keys' first rows.
        rows: rows (Parquet) or entries (JSON) read.
        keys: distinct keys seen (valid or not).
        steps: points per trajectory ``T`` of the valid entries.
    """

    path: Path
    format: PredictionFormat
    entries: list[PredictionEntry]
    rows: int
    keys: int
    steps: int

    @property
    def trajectory_field(self) -> str:
        """The trajectory's column (Parquet) or field (JSON), for messages."""
        return TRAJECTORY_FIELDS[self.format]


@dataclass(frozen=True)
class SampleModes:
    """The modes predicted for one sample, in the order of the file (world frame).

    Attributes:
        trajectories: ``(M, T, 2)`` float64 world coordinates, metres.
        probabilities: ``(M,)`` float64 (NaN where the file has none).
    """

    trajectories: NDArray[np.float64]
    probabilities: NDArray[np.float64]
