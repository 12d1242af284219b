"""Prediction files of any model: reading, validating and matching them to samples.

- :mod:`.av2`: :class:`Av2Submission`, the Argoverse 2 submission Parquet (and ontrack's
  predictions Parquet of an evaluation directory, the same columns plus ``sample_id``).
- :mod:`.nuscenes`: :class:`NuScenesPredictions`, the nuScenes prediction-challenge JSON.
- :mod:`.entries`: what both validate into (:class:`PredictionFile` of
  :class:`PredictionEntry`), and :class:`SampleModes`.
- :mod:`.problems`: :class:`PredictionFileError` and the :class:`ProblemLog` of what was not
  scored.
- :mod:`.matching`: :func:`match_predictions`, entries to samples.
- :mod:`.reading`: :func:`read_predictions`, a file of either format by its suffix.
"""

from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.formats.predictions.entries import (
    MAX_MODES,
    PredictionEntry,
    PredictionFile,
    PredictionFormat,
    SampleModes,
)
from ontrack.formats.predictions.matching import match_predictions, sample_keys
from ontrack.formats.predictions.nuscenes import NuScenesPredictions
from ontrack.formats.predictions.problems import PredictionFileError, ProblemLog
from ontrack.formats.predictions.reading import (
    PREDICTION_FORMATS,
    prediction_format,
    read_predictions,
)

__all__ = [
    "MAX_MODES",
    "PREDICTION_FORMATS",
    "Av2Submission",
    "NuScenesPredictions",
    "PredictionEntry",
    "PredictionFile",
    "PredictionFileError",
    "PredictionFormat",
    "ProblemLog",
    "SampleModes",
    "match_predictions",
    "prediction_format",
    "read_predictions",
    "sample_keys",
]
