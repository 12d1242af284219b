"""The evaluation directory's files: the summary of the scored rows, and writing them all.

:func:`build_summary` is the one place a :class:`~ontrack.formats.evaluation.summary.Summary`
is made (checkpoints and prediction files give it their counts and settings);
:func:`write_directory` writes the tables and the summary, each file atomically.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ontrack.formats.evaluation.attack_summary import AttackSummary
from ontrack.formats.evaluation.files import (
    ATTACKED_PREDICTIONS_FILE,
    PER_SAMPLE_FILE,
    PREDICTIONS_FILE,
    SUMMARY_FILE,
)
from ontrack.formats.evaluation.summary import Counts, Settings, Summary, Timing
from ontrack.formats.intervals import Interval
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.io import atomic_write_bytes
from ontrack.scoring.summary import summarise_attack, summarise_metrics

__all__ = ["build_summary", "ontrack_version", "plain_config", "write_directory"]


def ontrack_version() -> str:
    """The version that writes the summary (``settings.ontrack_version``)."""
    from ontrack import __version__

    return str(__version__)


def plain_config(value: Any) -> Any:
    """A run configuration as JSON-able containers (anything else as its string)."""
    from ontrack.io import to_jsonable

    if isinstance(value, Mapping):
        return {str(k): plain_config(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_config(v) for v in value]
    try:
        return to_jsonable(value)
    except TypeError:
        return str(value)


def build_summary(
    name: str,
    per_sample: pa.Table,
    counts: Counts,
    settings: Settings,
    started: float,
    *,
    problems: Sequence[str] = (),
    predict_seconds: float | None = None,
) -> Summary:
    """The summary of an evaluation's rows (see :mod:`ontrack.formats.evaluation.files`).

    Args:
        name: the evaluation's name.
        per_sample: the rows of per_sample.parquet.
        counts: what was scored and what was not.
        settings: what produced the rows.
        started: :func:`time.perf_counter` when the evaluation began: the timing covers
            everything up to the finished summary (loading, prediction, scoring, the
            intervals), not the writing of the files.
        problems: the first messages of what was not scored.
        predict_seconds: the predict loop's time (checkpoints).
    """
    metrics = {k: Interval(**v) for k, v in summarise_metrics(per_sample).items()}
    attack = summarise_attack(per_sample)
    seconds = time.perf_counter() - started
    scored = counts.predictions_matched
    return Summary(
        name=name,
        metrics=metrics,
        counts=counts,
        settings=settings,
        timing=Timing(seconds, scored / seconds if seconds > 0 else None, predict_seconds),
        problems=tuple(problems),
        attack=None if attack is None else _attack_summary(attack, counts.speed_corrected),
    )


def _attack_summary(raw: Mapping[str, Any], speed_corrected: int) -> AttackSummary:
    """The record of scoring's attack object, with the rows the speed correction slowed."""
    counts = {**raw["counts"], "speed_corrected": int(speed_corrected)}
    return AttackSummary.from_dict({**raw, "counts": counts}, "the scored attack rows")


def write_directory(
    out: Path,
    per_sample: pa.Table,
    summary: Summary,
    predictions: pa.Table | None = None,
    attacked: pa.Table | None = None,
) -> None:
    """Write an evaluation directory's files, each atomically (the directory must exist).

    Args:
        out: the evaluation directory.
        per_sample: per_sample.parquet's rows.
        summary: summary.json (written last: a directory with it is complete).
        predictions: predictions.parquet's rows (the predictions scored).
        attacked: attacked_predictions.parquet's rows (checkpoints with attack variants).
    """
    for file, table in [(ATTACKED_PREDICTIONS_FILE, attacked), (PREDICTIONS_FILE, predictions)]:
        if table is not None:
            Av2Submission(table).to_file(out / file)
    atomic_write_bytes(out / PER_SAMPLE_FILE, partial(pq.write_table, per_sample))
    summary.write(out / SUMMARY_FILE)
