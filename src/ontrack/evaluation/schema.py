"""The files of an evaluation directory: one place for their names and columns.

An evaluation directory (``ontrack evaluate ... --out DIR``) holds:

- :data:`PER_SAMPLE_FILE`: one row per scored sample (and per attack variant when the scene
  attack is evaluated): the :data:`KEY_COLUMNS`, the :data:`ATTACK_COLUMNS`, one float column per
  metric of :mod:`ontrack.metrics` named as its registry names it (``min_ade``, ``min_fde``,
  ``brier_min_fde``, ``offroad``, ...; NaN where the metric is not defined for the sample), and
  the :data:`PER_MODE_COLUMNS` (list columns, one value per mode).
- :data:`SUMMARY_FILE`: JSON ``{"name", "metrics": {name: Interval.to_dict()}, "counts": {...},
  "settings": {...}}``; ``settings`` holds what produced the results (data source, checkpoint or
  predictions file, sample settings), so that a report or a plot can find them again.
- :data:`PREDICTIONS_FILE`: the predictions in the Argoverse 2 submission schema
  (:data:`AV2_SUBMISSION_COLUMNS`, world frame, one row per mode) plus ``sample_id``.

Reports and plots read these files; they never recompute metrics.
"""

from __future__ import annotations

__all__ = [
    "ATTACK_COLUMNS",
    "AV2_SUBMISSION_COLUMNS",
    "KEY_COLUMNS",
    "NO_ATTACK",
    "PER_MODE_COLUMNS",
    "PER_SAMPLE_FILE",
    "PREDICTIONS_FILE",
    "SUMMARY_FILE",
]

PER_SAMPLE_FILE = "per_sample.parquet"
SUMMARY_FILE = "summary.json"
PREDICTIONS_FILE = "predictions.parquet"

#: Columns that identify a sample (``sample_id`` is unique within a source).
KEY_COLUMNS = ("sample_id", "scenario_id", "track_id", "timestamp", "dataset")

#: Columns that identify a scene-attack variant of a sample.
ATTACK_COLUMNS = ("attack_kind", "attack_power")

#: ``attack_kind`` of rows scored on the original scenes (their ``attack_power`` is 0).
NO_ATTACK = "none"

#: Per-mode values of the map metrics (list columns of length M).
PER_MODE_COLUMNS = ("offroad_per_mode", "direction_per_mode")

#: The Argoverse 2 motion-forecasting submission schema, one row per mode (world frame).
AV2_SUBMISSION_COLUMNS = (
    "scenario_id",
    "track_id",
    "probability",
    "predicted_trajectory_x",
    "predicted_trajectory_y",
)
