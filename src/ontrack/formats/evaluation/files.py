"""The files of an evaluation directory: one place for their names and columns.

An evaluation directory (``ontrack evaluate ... --out DIR``) holds:

- :data:`PER_SAMPLE_FILE`: one row per scored sample (and per attack variant when the scene
  attack is evaluated): the :data:`KEY_COLUMNS`, the :data:`ATTACK_COLUMNS`,
  :data:`ATTACK_SPEED_SCALE_COLUMN`, one float64 column
  per metric of :mod:`ontrack.metrics` named as its registry names it (``min_ade``, ``min_fde``,
  ``brier_min_fde``, ``offroad``, ...; every name of ``ontrack.metrics.METRICS``; NaN where the
  metric is not defined for the sample: no valid step, no map, or, for the map metrics, a
  target that is not a vehicle, see ``ontrack.data.batch.MAP_TARGET_TYPES``, or one without
  map coverage, see ``ontrack.data.batch.MAP_COVERAGE_DISTANCE``), the
  :data:`PER_MODE_COLUMNS` (list<float64> columns, one value per mode, in the order of the
  predictions: the model's for a checkpoint, the canonical order of a prediction file (see
  below); NaN for a mode the metric does not score) and :data:`NUM_MODES_COLUMN`
  (int64). Rows are in the order of the data source (and of :data:`ATTACK_COLUMNS` variants
  within a sample); ``sample_id`` + attack columns are unique.
- :data:`SUMMARY_FILE`: JSON ``{"name", "metrics": {name: Interval.to_dict()}, "counts": {...},
  "settings": {...}, "timing": {...}, "problems": [...]}``. ``metrics`` are bootstrap means
  over the rows with ``attack_kind == NO_ATTACK`` (see
  :func:`ontrack.scoring.stats.bootstrap_mean`; NaN values, i.e. samples a metric is not
  defined for, are left out and ``count`` says how many entered). ``counts`` has the
  :data:`COUNT_KEYS`. ``settings`` holds what produced the results (:data:`SETTINGS_KEYS`: data
  source, checkpoint or predictions file, sample settings, ...), so that a report or a plot can
  find them again. ``timing``: ``seconds`` (the whole call, loading
  the samples included), ``samples_per_second`` (scored samples over it) and, for checkpoints,
  ``predict_seconds`` (the predict loop alone). ``problems``: the first messages (file, row or
  key, field) of what was counted in ``counts``. Written and read only as its typed record,
  :class:`ontrack.formats.evaluation.summary.Summary`.
- :data:`PREDICTIONS_FILE`: the predictions in the Argoverse 2 submission schema
  (:data:`AV2_SUBMISSION_COLUMNS`, world frame, one row per mode) plus ``sample_id``; written by
  checkpoint evaluations (the model's predictions) and prediction-file evaluations (the file's
  predictions that were scored, each sample's modes in the order its per-mode columns follow),
  readable by ``ontrack evaluate --predictions`` (original scenes only) and drawn by
  ``ontrack plot``. Evaluated on a directory of ``ontrack attack export``, its rows keep the
  export ids (a prediction file for that export), while per_sample.parquet names the original
  samples and their variants.
- :data:`ATTACKED_PREDICTIONS_FILE` (checkpoint evaluations with ``--attack``): the model's
  predictions on every attacked variant, in the columns of :data:`PREDICTIONS_FILE` plus the
  :data:`ATTACK_COLUMNS`. Their world frame is the *bent* scene's (the warp acts in the agent
  frame, whose pose is unchanged, so ``to_agent`` with the sample's origin and yaw gives the
  agent frame of the attacked sample). ``ontrack plot --attack`` draws them; they are not a
  prediction file for ``--predictions`` (which scores original scenes only).

Scene attack (``ontrack evaluate CKPT --attack all``): per_sample.parquet holds, per sample, the
original row (``attack_kind == NO_ATTACK``, power 0) followed by one row per requested variant
in the order asked (``attack_kind`` a name of ``ontrack.attack.KINDS``, ``attack_power`` in
metres); every row is scored against its own scene (the attacked drivable area, centrelines and
warped ground truth). summary.json then has an :data:`ATTACK_SUMMARY_KEY` object:

- ``variants``: the variants as ``"KIND:POWER"`` strings, in order.
- ``metrics``: ``{"overall": {metric: Interval}, "per_kind": {kind: {...}}, "per_variant":
  {"KIND:POWER": {...}}}``. A per-variant value is the mean over the samples (one row each);
  ``overall`` and ``per_kind`` are the mean over samples of each sample's mean over the
  variants concerned (equal to the mean over all those rows when every variant of every sample
  is defined), and their intervals resample whole samples (the variants of one sample are not
  independent draws).
- ``worst_case``: ``{"sor": {"metric", "all": Interval, "per_kind": {kind: Interval}},
  "hor": {...}}`` (``metric``: the per_sample.parquet column it is computed from),
  the original benchmark's per-scene worst case over powers, scored as the benchmark scores
  its single prediction per scene: on the **most probable mode** (the first of equal
  probabilities). For a sample and variant, SOR = ``top_mode_offroad_point_rate`` (the
  fraction of that mode's points outside the drivable area: signed distance > 0, no margin)
  and HOR = ``top_mode_offroad_rate`` (1 if any of its points is outside, else 0). The worst
  case of a sample is the maximum over the powers of one kind (``per_kind``) or over every
  requested variant (``all``); the intervals are bootstrap means of it over samples, as
  fractions (reports show them in %). Summaries written before the top-mode columns existed
  name ``offroad_point_rate`` / ``offroad_mode_rate`` (every mode) in ``metric``.
- ``counts``: ``{"variants": N, "attacked_rows": ..., "speed_corrected": rows whose target
  history was slowed down by ``--speed-correction`` (0 without it)}``.

Predictions from elsewhere (``ontrack evaluate --predictions FILE``) come as the Argoverse 2
submission Parquet (:data:`AV2_SUBMISSION_COLUMNS`, optional ``sample_id``; one row per mode,
the rows of a key anywhere in the file) or the nuScenes prediction-challenge JSON (a list of
objects with the :data:`NUSCENES_FIELDS`, optional ``sample_id``), in world coordinates. Exact
copies of a row (or entry) are counted as duplicates, never modes; a key has at most
``ontrack.formats.predictions.reading.MAX_MODES`` (100) modes, whose per-mode columns come in the
canonical order (probability descending, ties by the trajectories); a coordinate farther than
``ontrack._limits.COORDINATE_RANGE`` (100 km) from its sample's origin is malformed. A
trajectory has either as many points as the samples' future (10 Hz) or a divisor of it: ``T``
points over the same horizon are compared with ground-truth steps
``(k + 1) * future_steps / T - 1`` (nuScenes' 12 points at 2 Hz: steps 5, 10, ..., 60 of the
10 Hz ground truth, i.e. its keyframes), and every metric is then computed on those ``T``
points (``settings.prediction_steps`` says so).

``ontrack data export`` writes :data:`EXPORT_COLUMNS` (one row per sample, world frame; see
:mod:`ontrack.formats.export`).
"""

from __future__ import annotations

from enum import StrEnum

# Re-exported for the importers of this module: the sample key and the export's columns are the
# contract of the export file (formats/export.py); per_sample.parquet keys its rows likewise.
from ontrack.formats.export import EXPORT_COLUMNS, KEY_COLUMNS

__all__ = [
    "ATTACKED_PREDICTIONS_FILE",
    "ATTACK_COLUMNS",
    "ATTACK_SPEED_SCALE_COLUMN",
    "ATTACK_SUMMARY_KEY",
    "AV2_SUBMISSION_COLUMNS",
    "COUNT_KEYS",
    "EXPORT_COLUMNS",
    "KEY_COLUMNS",
    "NO_ATTACK",
    "NUM_MODES_COLUMN",
    "NUSCENES_FIELDS",
    "PER_MODE_COLUMNS",
    "PER_SAMPLE_FILE",
    "PREDICTIONS_FILE",
    "PROBABILITY_TOLERANCE",
    "SAMPLE_ID_COLUMN",
    "SETTINGS_KEYS",
    "SUMMARY_FILE",
    "AttackProtocol",
    "variant_label",
]

PER_SAMPLE_FILE = "per_sample.parquet"
SUMMARY_FILE = "summary.json"
PREDICTIONS_FILE = "predictions.parquet"
ATTACKED_PREDICTIONS_FILE = "attacked_predictions.parquet"

#: Key of the scene-attack object of summary.json (module docstring).
ATTACK_SUMMARY_KEY = "attack"

#: Columns that identify a scene-attack variant of a sample.
ATTACK_COLUMNS = ("attack_kind", "attack_power")

#: Column of per_sample.parquet (float64): the factor a row's target was slowed down by (the
#: speed correction of ``--speed-correction`` or of an export); 1.0 when not slowed, and for
#: original scenes. Not part of a row's key.
ATTACK_SPEED_SCALE_COLUMN = "attack_speed_scale"

#: ``attack_kind`` of rows scored on the original scenes (their ``attack_power`` is 0).
NO_ATTACK = "none"


def variant_label(kind: str, power: float, *, signed: bool = False) -> str:
    """The ``"KIND:POWER"`` label of a scene-attack variant, as summary.json stores it.

    Args:
        kind: the attack kind (``attack_kind``).
        power: its power in metres (``attack_power``), written in the shortest form (``%g``:
            ``2.0`` -> ``"2"``, ``-0.5`` -> ``"-0.5"``).
        signed: write the sign of a positive power too (``"smooth_turn:+2"``), as the report's
            per-variant rows do.

    Returns:
        ``"smooth_turn:2"`` (``"smooth_turn:+2"`` with ``signed``).
    """
    return f"{kind}:{float(power):+g}" if signed else f"{kind}:{float(power):g}"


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

#: Number of modes of a row's prediction (int64 column of :data:`PER_SAMPLE_FILE`).
NUM_MODES_COLUMN = "num_modes"

#: The optional key column of prediction files (and the key of :data:`PREDICTIONS_FILE`).
SAMPLE_ID_COLUMN = "sample_id"

#: Fields of one entry of the nuScenes prediction-challenge JSON (world frame).
NUSCENES_FIELDS = ("instance", "sample", "prediction", "probabilities")

#: Mode probabilities whose sum differs from 1 by more than this are normalised (and counted).
PROBABILITY_TOLERANCE = 1e-5

#: Keys of ``summary["counts"]``: ``samples`` (samples of the data source that were loaded),
#: ``predictions`` (prediction keys in the file, or samples predicted by a checkpoint),
#: ``prediction_rows`` (rows / JSON entries read), ``predictions_matched`` (scored samples),
#: ``rows`` (rows of per_sample.parquet), ``samples_without_prediction`` and
#: ``predictions_without_sample`` (reason -> count), ``malformed`` (reason -> rows or entries
#: left out), ``normalised_probabilities`` (predictions whose probabilities were rescaled to
#: sum 1), ``mode_counts`` (modes -> predictions; several values are allowed and reported),
#: ``skipped`` (reason -> candidates of the source that did not become samples, as counted by
#: ``data prepare``), ``listing_skipped`` (files that were not read, with reason),
#: ``map_undefined`` (reason -> loaded samples whose map metrics are undefined, NaN and left
#: out of their means: ``no_map_coverage``, see ``ontrack.data.batch.MAP_COVERAGE_DISTANCE``),
#: ``speed_corrected`` (attacked rows whose target was slowed down by the speed correction),
#: ``not_in_split`` (side -> samples of the source left out because ``--split`` chose another
#: side of the training run's split; empty for ``--split all``).
COUNT_KEYS = (
    "samples",
    "predictions",
    "prediction_rows",
    "predictions_matched",
    "rows",
    "samples_without_prediction",
    "predictions_without_sample",
    "malformed",
    "normalised_probabilities",
    "mode_counts",
    "skipped",
    "listing_skipped",
    "map_undefined",
    "speed_corrected",
    "not_in_split",
)

#: Keys of ``summary["settings"]``: ``data`` (the ``--data`` string), ``checkpoint`` and
#: ``predictions`` (paths or None), ``predictions_format`` (``"av2-parquet"``,
#: ``"nuscenes-json"`` or None), ``prediction_steps`` (points per trajectory that were scored),
#: ``sample_config`` (``SampleConfig.to_dict()``), ``run_config`` (the checkpoint's resolved
#: training configuration, or None), ``model`` (name or None), ``batch_size``, ``device``,
#: ``devices``, ``limit``, ``strict``, ``metric_options`` (margins and thresholds of the
#: metrics), ``attack`` (the scene-attack variants as ``"KIND:POWER"`` strings, None without
#: ``--attack``), ``speed_correction`` (bool), ``split`` (``{"side": "all"}``, or for
#: ``--split train|val|test`` the side, the run's ``val_fraction``, ``test_fraction``,
#: ``split_seed``, ``by``, the recordings and samples per side among the evaluated ones and a
#: ``note`` when the split was recomputed), ``ontrack_version``.
SETTINGS_KEYS = (
    "data",
    "checkpoint",
    "predictions",
    "predictions_format",
    "prediction_steps",
    "sample_config",
    "run_config",
    "model",
    "batch_size",
    "device",
    "devices",
    "limit",
    "strict",
    "metric_options",
    "attack",
    "speed_correction",
    "split",
    "ontrack_version",
)


class AttackProtocol(StrEnum):
    """What an attack warps: a Table II value means something only with its protocol.

    Recorded as ``settings.attack_protocol`` (its value); the warps are
    :mod:`ontrack.attack`'s (``ontrack.attack.AttackProtocol`` is this class).

    - ``faithful`` (ontrack's): the whole scene as a car would see the bent road: area edges
      and centrelines densified (0.5 m) before warping, headings, velocities and centreline
      yaws through the warp's Jacobian, the ground-truth future warped; the speed correction
      on request. ``--attack all``: the 18 variants of ``ontrack.attack.TABLE_II_VARIANTS``.
    - ``paper`` (the paper's released code): positions only: every agent's history, the map
      polyline points and the drivable-area *vertices* (no densifying) move by ``f(x)``;
      headings, velocities, polyline directions, the ground-truth future and the centrelines
      the direction metric reads stay as recorded; never a speed correction. ``--attack
      all``: the same 18 variants.
    - ``s-attack`` (the original Scene Attack benchmark, Bahari et al., CVPR 2022): the
      geometry warped as in the ``faithful`` protocol (what DESIGN.md records of the
      benchmark, a warped map and history and a warped ground truth, is what the faithful
      warp does; where the benchmark's own choices are not recorded the faithful warp is
      used), plus the speed correction **always on**: the target's history slowed down along
      its path to ``sqrt(0.7 * 9.8 * R_min)`` (``ontrack.attack.warps.speed_limit``) and the
      warped ground truth re-spaced along the warped path by the same factor. ``R_min`` is the
      exact smallest radius over ``x`` in [5, 65] m (``ontrack.attack.warps.min_turn_radius``:
      1 mm grid plus the joins); the benchmark samples 100 evenly spaced points there, which
      misses the sharpest point of the double turn (its limit is up to 4% higher: 6.42 instead
      of 6.17 m/s at power 9). ``--attack all``: the 54 variants of
      ``ontrack.attack.S_ATTACK_VARIANTS`` (powers -9..9 except 0). Reported: per scene the
      worst case over powers (per kind and over all kinds) of SOR (fraction of the points of
      the **most probable mode** that are off the road) and HOR (1 if any of them is),
      averaged over scenes, in %.
    """

    FAITHFUL = "faithful"
    PAPER = "paper"
    S_ATTACK = "s-attack"
