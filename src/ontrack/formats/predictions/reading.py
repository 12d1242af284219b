"""Reading a prediction file of any format: the format from the suffix, then its validation.

Formats (world frame, metres; see :mod:`ontrack.formats.evaluation.files`), one object each,
which reads and writes it:

- :class:`~ontrack.formats.predictions.av2.Av2Submission`: the Argoverse 2 submission Parquet
  (``.parquet``, ``.pq``), one row per mode, with an optional ``sample_id`` column.
- :class:`~ontrack.formats.predictions.nuscenes.NuScenesPredictions`: the nuScenes
  prediction-challenge JSON (``.json``), one entry per key, with an optional ``sample_id``.

Both validate into a :class:`~ontrack.formats.predictions.entries.PredictionFile` (the checks
they share: :mod:`ontrack.formats.predictions._modes`); a file that cannot be read at all
raises :class:`~ontrack.formats.predictions.problems.PredictionFileError` at once, a malformed
row or entry is counted by the :class:`~ontrack.formats.predictions.problems.ProblemLog` and
left out (or raises with ``strict``). Messages name the file, the row (or entry) and key, and
the field. Different mode counts across samples are allowed and reported (``mode_counts``).
:func:`~ontrack.formats.predictions.matching.match_predictions` then pairs the entries with the
samples.
"""

from __future__ import annotations

import os
from pathlib import Path

from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.formats.predictions.entries import MAX_MODES, PredictionEntry, PredictionFile
from ontrack.formats.predictions.matching import match_predictions, sample_keys
from ontrack.formats.predictions.nuscenes import NuScenesPredictions
from ontrack.formats.predictions.problems import PredictionFileError, ProblemLog

__all__ = [
    "MAX_MODES",
    "PREDICTION_FORMATS",
    "PredictionEntry",
    "PredictionFile",
    "PredictionFileError",
    "ProblemLog",
    "match_predictions",
    "prediction_format",
    "read_predictions",
    "sample_keys",
]

#: The objects of the prediction-file formats, by the name summary.json gives the format.
PREDICTION_FORMATS: dict[str, type[Av2Submission] | type[NuScenesPredictions]] = {
    f.format: f for f in (Av2Submission, NuScenesPredictions)
}


def prediction_format(path: Path) -> type[Av2Submission] | type[NuScenesPredictions]:
    """The format object of a prediction file, from its suffix.

    Raises:
        PredictionFileError: for a suffix of no format.
    """
    suffix = path.suffix.lower()
    for fmt in PREDICTION_FORMATS.values():
        if suffix in fmt.suffixes:
            return fmt
    raise PredictionFileError(
        f"{path}: unknown prediction format (expected an Argoverse 2 submission .parquet or a "
        "nuScenes prediction-challenge .json)"
    )


def read_predictions(
    path: str | os.PathLike[str], horizon: int, problems: ProblemLog
) -> PredictionFile:
    """Read and validate a prediction file (format from the suffix: .parquet or .json).

    Needs nothing of the data source but its future length, so it runs before the source is
    read: a file that cannot be scored fails in seconds.

    Args:
        path: the file.
        horizon: the samples' future steps; trajectories have ``horizon`` points or a divisor
            of it (the most common valid length of the file; other lengths are malformed).
        problems: where malformed rows are counted (or raised with ``strict``).

    Raises:
        FileNotFoundError: if the file does not exist.
        PredictionFileError: for a file that cannot be read, missing columns or fields, a
            column of the wrong type, no rows, no usable trajectory length, or (``strict``)
            any malformed row.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: prediction file not found")
    return prediction_format(p).from_file(p).validate(horizon, problems)
