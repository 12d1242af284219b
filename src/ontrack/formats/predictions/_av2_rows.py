"""The checks of an Argoverse 2 submission's schema and rows (for :class:`.av2.Av2Submission`).

Types before any row is read (:func:`check_schema`); then per row its key (:func:`row_keys`)
and what makes the row unusable (:func:`row_problems`), counted in a
:class:`~ontrack.formats.predictions.problems.ProblemLog`.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ontrack._arrow import arrow_numpy
from ontrack.formats.evaluation.files import (
    AV2_SUBMISSION_COLUMNS,
    SAMPLE_ID_COLUMN,
)
from ontrack.formats.predictions._modes import (
    LENGTH,
    MISSING,
)
from ontrack.formats.predictions.problems import PredictionFileError, ProblemLog

if TYPE_CHECKING:
    import pyarrow as pa

#: The trajectory columns.
X_COLUMN, Y_COLUMN = "predicted_trajectory_x", "predicted_trajectory_y"
_X, _Y = X_COLUMN, Y_COLUMN

#: Several windows of a log (AV2 sensor logs) share a scenario_id/track_id: their modes land in
#: one key, too many of them, or an ambiguous one (``match_predictions`` says so too).
WINDOWS_HINT = (
    f"; if the source has several windows per scenario_id/track_id (Argoverse 2 sensor "
    f"logs), a {SAMPLE_ID_COLUMN!r} column is needed to tell them apart"
)


def _is_number_type(t: pa.DataType) -> bool:
    import pyarrow as pa

    return bool(pa.types.is_floating(t) or pa.types.is_integer(t))


def _is_key_type(t: pa.DataType) -> bool:
    import pyarrow as pa

    if pa.types.is_dictionary(t):
        return _is_key_type(t.value_type)
    return bool(
        pa.types.is_string(t)
        or pa.types.is_large_string(t)
        or pa.types.is_string_view(t)
        or pa.types.is_integer(t)
    )


def _is_trajectory_type(t: pa.DataType) -> bool:
    import pyarrow as pa

    listy = (
        pa.types.is_list(t)
        or pa.types.is_large_list(t)
        or pa.types.is_fixed_size_list(t)
        or pa.types.is_list_view(t)
        or pa.types.is_large_list_view(t)
    )
    return bool(listy and _is_number_type(t.value_type))


def check_schema(path: Path, schema: pa.Schema) -> None:
    """Every column the format needs is there with a usable Arrow type (else an error)."""
    missing = [c for c in AV2_SUBMISSION_COLUMNS if c not in schema.names]
    if missing:
        raise PredictionFileError(
            f"{path}: missing columns {missing} (the Argoverse 2 submission schema has "
            f"{list(AV2_SUBMISSION_COLUMNS)}, plus an optional {SAMPLE_ID_COLUMN!r})"
        )
    expected: list[tuple[str, Callable[[pa.DataType], bool], str]] = [
        ("scenario_id", _is_key_type, "strings (or integers)"),
        ("track_id", _is_key_type, "strings (or integers)"),
        ("probability", _is_number_type, "numbers (float or integer; not bool or string)"),
        (_X, _is_trajectory_type, "lists of numbers (list<double>)"),
        (_Y, _is_trajectory_type, "lists of numbers (list<double>)"),
    ]
    if SAMPLE_ID_COLUMN in schema.names:
        expected.append((SAMPLE_ID_COLUMN, _is_key_type, "strings (or integers)"))
    for name, ok, what in expected:
        t = schema.field(name).type
        if not ok(t):
            raise PredictionFileError(f"{path}: column {name!r}: expected {what}, got {t}")


@dataclass(frozen=True)
class FloatLists:
    """A list<number> column, flattened.

    Attributes:
        values: every row's numbers, one after the other.
        lengths: ``(n,)`` numbers per row (-1: the list is null).
        has_null: ``(n,)`` the row's list holds a null value.
    """

    values: NDArray[np.float64]
    lengths: NDArray[np.int64]
    has_null: NDArray[np.bool_]

    @staticmethod
    def of(table: pa.Table, name: str) -> FloatLists:
        import pyarrow as pa
        import pyarrow.compute as pc

        col = table.column(name).cast(pa.large_list(pa.float64())).combine_chunks()
        lengths = np.diff(arrow_numpy(col.offsets)).astype(np.int64)
        lengths[arrow_numpy(col.is_null())] = -1
        flat = pc.list_flatten(col)
        values = arrow_numpy(flat).astype(np.float64)
        nulls = np.concatenate([[0], np.cumsum(arrow_numpy(flat.is_null()))])
        ends = np.cumsum(np.maximum(lengths, 0))
        starts = ends - np.maximum(lengths, 0)
        return FloatLists(values, lengths, (nulls[ends] - nulls[starts]) > 0)

    @property
    def starts(self) -> NDArray[np.int64]:
        """``(n,)`` where each row's values begin in :attr:`values`."""
        sizes = np.maximum(self.lengths, 0)
        starts: NDArray[np.int64] = np.cumsum(sizes) - sizes
        return starts


@dataclass(frozen=True)
class Keys:
    """The key of every row: ``group`` ``(n,)`` numbers the keys by first row (-1: no key)."""

    keys: list[tuple[str, Hashable]]
    labels: list[str]
    group: NDArray[np.int64]


def row_keys(path: Path, table: pa.Table, problems: ProblemLog) -> Keys:
    """Key the rows by ``sample_id`` when it has one, else ``(scenario_id, track_id)``.

    A row with neither is counted (``missing key``) and has group -1.
    """
    n = table.num_rows
    has_id = SAMPLE_ID_COLUMN in table.column_names
    scen = table.column("scenario_id").to_pylist()
    track = table.column("track_id").to_pylist()
    ids = table.column(SAMPLE_ID_COLUMN).to_pylist() if has_id else [None] * n
    keys: dict[tuple[str, Hashable], int] = {}
    labels: list[str] = []
    group = np.empty(n, dtype=np.int64)
    for i in range(n):
        if ids[i] is not None:
            key: tuple[str, Hashable] = ("sample_id", str(ids[i]))
            label = repr(str(ids[i]))
        elif scen[i] is None or track[i] is None:
            name = "scenario_id" if scen[i] is None else "track_id"
            problems.report(
                "malformed",
                "missing key",
                f"{path}: row {i}: {name}: missing value (null)"
                + (f" and no {SAMPLE_ID_COLUMN}" if has_id else ""),
            )
            group[i] = -1
            continue
        else:
            key = ("scenario_track", (str(scen[i]), str(track[i])))
            label = f"({str(scen[i])!r}, {str(track[i])!r})"
        if key not in keys:
            keys[key] = len(keys)
            labels.append(label)
        group[i] = keys[key]
    return Keys(list(keys), labels, group)


def row_problems(
    xs: FloatLists, ys: FloatLists, prob_null: NDArray[np.bool_], steps: int
) -> dict[int, tuple[int, str, str]]:
    """Row -> (reason code, column, what is wrong) for null values and wrong lengths."""
    problems: dict[int, tuple[int, str, str]] = {}
    x_len, y_len = xs.lengths, ys.lengths
    flagged = (x_len != steps) | (y_len != steps) | xs.has_null | ys.has_null | prob_null
    for r in np.flatnonzero(flagged).tolist():
        x_missing = x_len[r] < 0 or xs.has_null[r]
        y_missing = y_len[r] < 0 or ys.has_null[r]
        if x_missing or y_missing or prob_null[r]:
            name = _X if x_missing else _Y if y_missing else "probability"
            problems[r] = (MISSING, name, "missing value (null)")
        else:
            name = _X if x_len[r] != steps else _Y
            got = x_len[r] if x_len[r] != steps else y_len[r]
            problems[r] = (LENGTH, name, f"expected {steps} points (as the other rows), got {got}")
    return problems


def points(xs: FloatLists, ys: FloatLists, good: NDArray[np.bool_], steps: int) -> Any:
    """``(n, steps, 2)`` float64 points of the ``good`` rows (zeros elsewhere, never read)."""
    traj = np.zeros((len(good), steps, 2), dtype=np.float64)
    offsets = np.arange(steps)
    traj[good, :, 0] = xs.values[xs.starts[good, None] + offsets]
    traj[good, :, 1] = ys.values[ys.starts[good, None] + offsets]
    return traj
