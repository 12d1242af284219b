"""Reading an evaluation directory back: the per-sample table and the summary, validated.

:func:`load_evaluation` is how reports and plots read what ``ontrack evaluate`` wrote (the
contract is :mod:`ontrack.formats.evaluation.files`). Everything is checked once, here, so that a
report never works on a half-understood file: a missing file, a missing or mistyped column, a
duplicate key or a malformed summary raises :class:`EvaluationFormatError` naming the file and
the column (or JSON field) and saying what was expected.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from ontrack._arrow import arrow_numpy, read_parquet
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    ATTACK_SPEED_SCALE_COLUMN,
    ATTACKED_PREDICTIONS_FILE,
    KEY_COLUMNS,
    NO_ATTACK,
    PER_MODE_COLUMNS,
    PER_SAMPLE_FILE,
    PREDICTIONS_FILE,
    SUMMARY_FILE,
)
from ontrack.formats.evaluation.summary import EvaluationFormatError, Settings, Summary
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.formats.predictions.entries import SampleModes
from ontrack.formats.predictions.problems import PredictionFileError

__all__ = [
    "Evaluation",
    "EvaluationFormatError",
    "SamplePredictions",
    "load_evaluation",
    "load_predictions",
    "row_keys",
]

#: Columns of ``per_sample.parquet`` that are neither keys, attack columns nor metrics.
_NON_METRIC_COLUMNS = frozenset(
    (*KEY_COLUMNS, *ATTACK_COLUMNS, ATTACK_SPEED_SCALE_COLUMN, *PER_MODE_COLUMNS, "num_modes")
)


@dataclass
class Evaluation:
    """One evaluation directory, read and validated.

    Attributes:
        path: the directory.
        name: the evaluation's name (``summary.json``'s ``name``, else the directory name).
        summary: its ``summary.json`` (None for an evaluation made in memory, such as the
            rows of several seeds pooled by a report).
        keys: ``(R,)`` per-row key ``"{sample_id}|{attack_kind}|{attack_power}"`` (unique).
        sample_id: ``(R,)`` sample ids (object array of str).
        attack_kind: ``(R,)`` attack kinds (``"none"`` for original scenes).
        attack_power: ``(R,)`` float64 attack powers (0 for original scenes).
        metrics: metric name -> ``(R,)`` float64 values, NaN where not defined; in file order.
    """

    path: Path
    name: str
    summary: Summary | None
    keys: NDArray[np.object_]
    sample_id: NDArray[np.object_]
    attack_kind: NDArray[np.object_]
    attack_power: NDArray[np.float64]
    metrics: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    @property
    def settings(self) -> Settings:
        """What produced the results (its summary's settings).

        Raises:
            EvaluationFormatError: for an evaluation without a summary (made in memory).
        """
        if self.summary is None:
            raise EvaluationFormatError(
                f"{self.path}: {self.name}: no summary.json (made in memory)"
            )
        return self.summary.settings

    @property
    def original(self) -> NDArray[np.bool_]:
        """``(R,)`` rows scored on the original (not attacked) scenes."""
        mask: NDArray[np.bool_] = self.attack_kind == NO_ATTACK
        return mask

    @property
    def has_attacks(self) -> bool:
        """True when some rows were scored on attacked scenes."""
        return bool((~self.original).any())

    @property
    def attack_protocol(self) -> str | None:
        """What the attack warped (``ontrack.attack.AttackProtocol``'s value).

        None without attacked rows or without a summary (an evaluation made in memory);
        ``"faithful"`` for a summary written before the protocol was recorded.
        """
        if not self.has_attacks or self.summary is None:
            return None
        return self.summary.settings.attack_protocol or "faithful"

    def values(self, metric: str) -> NDArray[np.float64]:
        """``(R,)`` values of ``metric``, all NaN when this evaluation has no such column."""
        got = self.metrics.get(metric)
        return np.full(len(self.keys), np.nan) if got is None else got

    def __len__(self) -> int:
        return len(self.keys)


def _fail(path: Path, what: str) -> EvaluationFormatError:
    return EvaluationFormatError(f"{path}: {what}")


def row_keys(
    sample_id: NDArray[np.object_], kind: NDArray[np.object_], power: NDArray[np.float64]
) -> NDArray[np.object_]:
    """The join key of rows: ``"{sample_id}|{attack_kind}|{attack_power:g}"``."""
    return np.array(
        [f"{s}|{k}|{p:g}" for s, k, p in zip(sample_id, kind, power, strict=True)], dtype=object
    )


def _column(table: pa.Table, file: Path, name: str) -> pa.ChunkedArray:
    if name not in table.column_names:
        raise _fail(
            file, f"column {name!r} is missing (has: {', '.join(table.column_names) or 'none'})"
        )
    return table.column(name)


def load_evaluation(path: str | os.PathLike[str]) -> Evaluation:
    """Read and validate an evaluation directory.

    Args:
        path: a directory written by ``ontrack evaluate`` (``per_sample.parquet`` and
            ``summary.json``).

    Returns:
        The evaluation; metric columns are every float column that is not a key, attack or
        per-mode column.

    Raises:
        EvaluationFormatError: for a missing directory or file, a directory still being written
            or left incomplete by a killed writer, a missing key or attack column,
            a metric column that is not numeric, a null key, or two rows with the same
            ``(sample_id, attack_kind, attack_power)``; the message names the file and column.
    """
    from ontrack.io import IncompleteOutputError, check_complete

    root = Path(path)
    if not root.is_dir():
        raise EvaluationFormatError(f"{root}: not an evaluation directory (does not exist)")
    try:
        check_complete(root)
    except IncompleteOutputError as exc:
        raise EvaluationFormatError(str(exc)) from None
    summary = Summary.read(root / SUMMARY_FILE)
    file = root / PER_SAMPLE_FILE
    if not file.is_file():
        raise _fail(file, "missing (expected the per-sample table written by `ontrack evaluate`)")
    try:
        table = read_parquet(file)
    except (OSError, pa.ArrowInvalid) as exc:
        raise _fail(file, f"not a readable Parquet file ({exc})") from exc
    for name in (*KEY_COLUMNS, *ATTACK_COLUMNS):
        _column(table, file, name)
    sample_id = np.asarray(table.column("sample_id").to_pylist(), dtype=object)
    if any(s is None or s == "" for s in sample_id):
        raise _fail(file, "column 'sample_id': empty or null values")
    kinds = np.asarray(table.column("attack_kind").to_pylist(), dtype=object)
    if any(not isinstance(k, str) for k in kinds):
        raise _fail(file, "column 'attack_kind': expected strings ('none' for original scenes)")
    power_col = table.column("attack_power")
    if not pa.types.is_floating(power_col.type) and not pa.types.is_integer(power_col.type):
        raise _fail(file, f"column 'attack_power': expected numbers, got {power_col.type}")
    power = np.asarray(arrow_numpy(power_col), dtype=np.float64)
    keys = row_keys(sample_id, kinds, power)
    unique, counts = np.unique(keys, return_counts=True)
    if len(unique) != len(keys):
        dup = unique[counts > 1][0]
        raise _fail(
            file,
            f"duplicate key {dup!r} (sample_id|attack_kind|attack_power): "
            f"{int((counts > 1).sum())} keys appear more than once",
        )
    metrics: dict[str, NDArray[np.float64]] = {}
    for name in table.column_names:
        if name in _NON_METRIC_COLUMNS:
            continue
        col = table.column(name)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise _fail(
                file,
                f"column {name!r}: expected a float metric column (registry name), got {col.type}",
            )
        metrics[name] = np.asarray(arrow_numpy(col), dtype=np.float64)
    return Evaluation(
        path=root,
        name=summary.name or root.name,
        summary=summary,
        keys=keys,
        sample_id=sample_id,
        attack_kind=kinds,
        attack_power=power,
        metrics=metrics,
    )


#: The modes one evaluation predicted for one sample (world frame), as the file holds them.
SamplePredictions = SampleModes


def load_predictions(
    evaluation: Evaluation,
    sample_ids: list[str] | None = None,
    attack: tuple[str, float] | None = None,
) -> dict[str, SampleModes]:
    """The predictions of an evaluation directory, grouped by sample.

    Args:
        evaluation: the evaluation whose ``predictions.parquet`` is read.
        sample_ids: only these samples (all when None).
        attack: instead, the predictions on this scene-attack variant ``(kind, power)``, from
            ``attacked_predictions.parquet`` (world frame of the bent scene).

    Returns:
        sample_id -> its modes, in file order.

    Raises:
        EvaluationFormatError: for a missing file or column, or modes of one sample with
            different lengths.
    """
    file = evaluation.path / (PREDICTIONS_FILE if attack is None else ATTACKED_PREDICTIONS_FILE)
    if not file.is_file():
        why = (
            "the plot draws the modes written by `ontrack evaluate`"
            if attack is None
            else "written by `ontrack evaluate CKPT --attack ...`; this evaluation has no "
            "predictions on attacked scenes"
        )
        raise _fail(file, f"missing ({why})")
    try:
        return Av2Submission.from_file(file).by_sample(sample_ids, attack)
    except PredictionFileError as exc:
        raise EvaluationFormatError(str(exc)) from exc
