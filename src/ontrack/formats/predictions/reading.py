"""Prediction files: read the Argoverse 2 submission Parquet and the nuScenes JSON, match keys.

Formats (world frame, metres; see :mod:`ontrack.formats.evaluation.files`):

- Argoverse 2 submission Parquet: one row per mode with ``scenario_id``, ``track_id``,
  ``probability``, ``predicted_trajectory_x`` and ``predicted_trajectory_y`` (lists of ``T``
  numbers); an optional ``sample_id`` column keys sliding windows of logs (several samples share
  a ``(scenario_id, track_id)`` there). The format does not order its rows: the rows of one key
  are its modes wherever they are in the file.
- nuScenes prediction-challenge JSON: a list of ``{"instance", "sample", "prediction" (M, T, 2),
  "probabilities" (M,)}``; an optional ``"sample_id"`` keys samples without tokens. A sample
  made from the nuScenes prediction sample ``scene-XXXX_<instance>_<sample>`` (its scenario id)
  of the target ``<instance>`` (its track id) has the key ``(instance, sample)``. The format
  gives a key one entry: a copy of an entry is a ``duplicate entry`` (counted, left out), two
  different entries of one key are ``conflicting entries`` (the key is left out).

Modes: a row (JSON: a mode of an entry) identical to another one of its key, the same trajectory
and probability, is a duplicate (``duplicate row``, JSON ``duplicate mode``): counted, never an
extra mode. The modes of a key are put in one canonical order, probability descending, ties by
the trajectories compared point by point (``x`` then ``y`` of the first point, then of the
second, ...), so that the order of the rows never changes a score or a per-mode column. A key
with more than :data:`MAX_MODES` distinct modes is counted (``too many modes``) and left out.

Types and values, checked before any sample is read: the columns' Arrow types (a trajectory is
a list of numbers, a probability a number, a key a string or an integer; a boolean or a string
where a number belongs is an error naming the column; in JSON a ``true`` or a ``"0.5"`` is a
``wrong type`` entry); non-finite coordinates or probabilities, negative probabilities and
probabilities summing to 0 leave the key out. When matched, a trajectory farther than
:data:`~ontrack._validation.COORDINATE_RANGE` from its sample's origin in ``x`` or ``y`` is
``coordinate out of range`` (left out: no geometry is exact there). Probabilities whose sum
differs from 1 by more than :data:`~ontrack.formats.evaluation.files.PROBABILITY_TOLERANCE` are
normalised (divided by their largest value first, so that 1e308 does not overflow) and counted
(an error with ``strict``).

Problems are handled by a :class:`ProblemLog`: a file that cannot be read at all (not found,
not Parquet or JSON, missing columns or fields, a column of the wrong type, no rows, JSON nested
too deeply) raises :class:`PredictionFileError` at once; a malformed row or entry and every
unmatched key are counted by reason and left out, or raise with ``strict``. Messages name the
file, the row (or entry) and key, and the field. Different mode counts across samples are
allowed and reported (``mode_counts``).
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from ontrack._validation import COORDINATE_RANGE
from ontrack.formats.evaluation.files import (
    AV2_SUBMISSION_COLUMNS,
    NUSCENES_FIELDS,
    PROBABILITY_TOLERANCE,
    SAMPLE_ID_COLUMN,
)

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "MAX_MODES",
    "PredictionEntry",
    "PredictionFile",
    "PredictionFileError",
    "ProblemLog",
    "match_predictions",
    "read_predictions",
]

PredictionFormat = Literal["av2-parquet", "nuscenes-json"]

#: How many problem messages a summary keeps (all of them are counted).
MAX_EXAMPLES = 20

#: Most distinct modes one key may have; a key with more is counted (``too many modes``) and
#: left out. Benchmarks score 6 (Argoverse 2, Waymo) to 25 (nuScenes); 100 leaves room for
#: models scored before their mode selection (MTR's 64 queries) while a key's memory stays
#: small (the scoring memory is bounded whatever the mode count, see
#: :func:`ontrack.losses.diversity.pairwise_mode_distance`).
MAX_MODES = 100

_NUSCENES_ID = re.compile(r"^scene-\d+_(?P<instance>[^_/]+)_(?P<sample>[^_/]+)$")

#: Reasons that leave a whole key out, in the order they are checked: a key with several
#: problems is counted once, under the first of them (whatever the order of its rows).
_MISSING, _LENGTH, _TRAJ_NOT_FINITE, _PROB_NOT_FINITE, _NEGATIVE = range(1, 6)
_KEY_REASONS = {
    _MISSING: "missing value",
    _LENGTH: "wrong trajectory length",
    _TRAJ_NOT_FINITE: "non-finite trajectory",
    _PROB_NOT_FINITE: "non-finite probability",
    _NEGATIVE: "negative probability",
}


class PredictionFileError(ValueError):
    """A prediction file that cannot be scored as asked (names file, row or key, field)."""


@dataclass
class ProblemLog:
    """Counts of everything that was not scored, by category and reason.

    Attributes:
        strict: raise :class:`PredictionFileError` at the first problem instead of counting.
        counts: category -> reason -> count (categories: ``malformed``,
            ``samples_without_prediction``, ``predictions_without_sample``).
        normalised: predictions whose probabilities were rescaled.
        examples: the first :data:`MAX_EXAMPLES` messages.
    """

    strict: bool = False
    counts: dict[str, Counter[str]] = field(default_factory=dict)
    normalised: int = 0
    examples: list[str] = field(default_factory=list)

    def report(self, category: str, reason: str, message: str) -> None:
        """Count one problem (or raise with ``strict``)."""
        if self.strict:
            raise PredictionFileError(f"{message} (--strict)")
        self.counts.setdefault(category, Counter())[reason] += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append(message)

    def count(self, category: str) -> dict[str, int]:
        """Reason -> count of one category (empty when none)."""
        return dict(sorted(self.counts.get(category, Counter()).items()))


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
        return "predicted_trajectory_x/y" if self.format == "av2-parquet" else "prediction"


def _format_of(path: Path) -> PredictionFormat:
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "av2-parquet"
    if suffix == ".json":
        return "nuscenes-json"
    raise PredictionFileError(
        f"{path}: unknown prediction format (expected an Argoverse 2 submission .parquet or a "
        "nuScenes prediction-challenge .json)"
    )


def _allowed_steps(horizon: int) -> list[int]:
    return [t for t in range(1, horizon + 1) if horizon % t == 0]


def _most_common_steps(lengths: Sequence[int], horizon: int, path: Path) -> int:
    allowed = set(_allowed_steps(horizon))
    counts = Counter(n for n in lengths if n in allowed)
    if not counts:
        seen = sorted(set(lengths))[:5]
        raise PredictionFileError(
            f"{path}: wrong trajectory length: no trajectory has {horizon} points (the samples' "
            f"future) or a divisor of it (a coarser rate over the same horizon); got {seen}"
        )
    return max(counts, key=lambda n: (counts[n], n))


def _rows_label(rows: Sequence[int]) -> str:
    """``row 3``, ``rows 6-11`` (contiguous) or ``rows 2, 9, 14 and 3 more``."""
    if len(rows) == 1:
        return f"row {rows[0]}"
    if rows[-1] - rows[0] == len(rows) - 1:
        return f"rows {rows[0]}-{rows[-1]}"
    shown = ", ".join(str(r) for r in rows[:3])
    return f"rows {shown}" + (f" and {len(rows) - 3} more" if len(rows) > 3 else "")


@dataclass(frozen=True)
class _Modes:
    """Candidate modes of a file, one row per mode, each in a group (a key, or a JSON entry).

    Attributes:
        group: ``(n,)`` group of each row (``0 .. G-1``, numbered by first appearance).
        trajectories: ``(n, T, 2)``; anything where ``problems`` holds the row.
        probabilities: ``(n,)``.
        problems: row -> (a :data:`_KEY_REASONS` code, field, what is wrong) found while
            reading (missing values, lengths); the value checks run on every other row.
        row_name: row -> its name in messages (``row 7``, ``mode 2``).
        group_where: group -> its rows or entry in messages.
        group_label: group -> its key in messages.
        trajectory_field, probability_field: names of the fields, for messages.
        duplicate_reason: the reason a copy of a row is counted under.
        too_many_hint: group -> what to add to the message of a group with too many modes.
    """

    group: NDArray[np.int64]
    trajectories: NDArray[np.float64]
    probabilities: NDArray[np.float64]
    problems: dict[int, tuple[int, str, str]]
    row_name: Callable[[int], str]
    group_where: Callable[[int], str]
    group_label: Callable[[int], str]
    trajectory_field: str
    probability_field: str
    duplicate_reason: str
    too_many_hint: Callable[[int], str]


@dataclass(frozen=True)
class _GroupModes:
    """The distinct modes of one group, in the canonical order."""

    group: int
    trajectories: NDArray[np.float64]
    probabilities: NDArray[np.float64]
    normalised: bool


def _row_codes(modes: _Modes) -> NDArray[np.int64]:
    """``(n,)`` the first problem of each row (a :data:`_KEY_REASONS` code), 0 for none."""
    n = len(modes.group)
    code = np.zeros(n, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        finite_traj = np.isfinite(modes.trajectories).all(axis=(1, 2))
        negative = modes.probabilities < 0
    code[negative] = _NEGATIVE
    code[~np.isfinite(modes.probabilities)] = _PROB_NOT_FINITE
    code[~finite_traj] = _TRAJ_NOT_FINITE
    for row, (reason, _, _) in modes.problems.items():
        code[row] = reason
    return code


def _value_detail(modes: _Modes, code: int, row: int) -> tuple[str, str]:
    if code in (_MISSING, _LENGTH):
        _, name, detail = modes.problems[row]
        return name, detail
    if code == _TRAJ_NOT_FINITE:
        return modes.trajectory_field, "NaN or inf value"
    if code == _PROB_NOT_FINITE:
        return modes.probability_field, "NaN or inf value"
    return modes.probability_field, f"negative value {float(modes.probabilities[row])}"


def _canonical_order(
    group: NDArray[np.int64], flat: NDArray[np.float64], prob: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Order rows by group, probability descending, then trajectory; flag exact copies.

    Args:
        group: ``(n,)``.
        flat: ``(n, 2T)`` trajectories, point by point (``-0.0`` already made ``0.0``).
        prob: ``(n,)``.

    Returns:
        ``order`` ``(n,)`` and ``copy`` ``(n,)`` (in that order): the row equals the one before
        it (same group, probability and trajectory). Among equal rows the first of the file
        comes first (the sort is stable), so the copies are the later rows.
    """
    first = np.lexsort((-prob, group))
    g, p = group[first], prob[first]
    tied = np.zeros(len(first), dtype=bool)
    same = (g[1:] == g[:-1]) & (p[1:] == p[:-1])
    tied[1:] |= same
    tied[:-1] |= same
    rank = np.zeros(len(group), dtype=np.int64)
    if tied.any():
        # Only rows that tie on probability need the (costlier) trajectory comparison.
        rows = first[tied]
        rank[rows] = np.unique(flat[rows], axis=0, return_inverse=True)[1].ravel()
    order = np.lexsort((rank, -prob, group))
    copy = np.zeros(len(order), dtype=bool)
    g, p, r = group[order], prob[order], rank[order]
    copy[1:] = (g[1:] == g[:-1]) & (p[1:] == p[:-1]) & (r[1:] == r[:-1])
    return order, copy


def _normalise(
    prob: NDArray[np.float64], prefix: str, field_name: str, problems: ProblemLog
) -> tuple[NDArray[np.float64], bool] | None:
    """Probabilities that sum to 1 (and whether they were rescaled); None if they sum to 0.

    Dividing by the largest value first keeps the sum finite (six values of 1e308 do not
    overflow to inf, whose reciprocal would make every probability 0).
    """
    largest = float(prob.max())
    if largest <= 0:
        problems.report(
            "malformed",
            "probabilities sum to 0",
            f"{prefix}: {field_name}: all probabilities are 0",
        )
        return None
    scaled = prob / largest
    scaled_total = float(scaled.sum())
    with np.errstate(over="ignore"):
        total = scaled_total * largest
    if abs(total - 1.0) <= PROBABILITY_TOLERANCE:
        return prob, False
    if problems.strict:
        raise PredictionFileError(
            f"{prefix}: {field_name}: probabilities sum to {total:.6g}, not 1 (--strict)"
        )
    return scaled / scaled_total, True


def _group_modes(path: Path, modes: _Modes, problems: ProblemLog) -> list[_GroupModes]:
    """Check, de-duplicate and order the modes of every group (counting what is left out).

    Returns:
        The groups that are scored, by group number.
    """
    n = len(modes.group)
    if n == 0:
        return []
    code = _row_codes(modes)
    groups = int(modes.group.max()) + 1
    worst = np.full(groups, len(_KEY_REASONS) + 1, dtype=np.int64)
    bad = code > 0
    np.minimum.at(worst, modes.group[bad], code[bad])
    for refused in np.flatnonzero(worst <= len(_KEY_REASONS)).tolist():
        reason = int(worst[refused])
        row = int(np.flatnonzero((modes.group == refused) & (code == reason))[0])
        name, detail = _value_detail(modes, reason, row)
        problems.report(
            "malformed",
            _KEY_REASONS[reason],
            f"{path}: {modes.group_where(refused)} (key {modes.group_label(refused)}): "
            f"{modes.row_name(row)}: {name}: {detail}",
        )
    kept = np.flatnonzero(worst[modes.group] > len(_KEY_REASONS))
    group = modes.group[kept]
    traj = modes.trajectories[kept] + 0.0  # -0.0 -> 0.0: equal values, one order
    prob = modes.probabilities[kept] + 0.0
    order, copy = _canonical_order(group, traj.reshape(len(kept), 2 * traj.shape[1]), prob)
    run_start = np.maximum.accumulate(np.where(copy, 0, np.arange(len(order))))
    for i in np.flatnonzero(copy):
        row, earlier = int(kept[order[i]]), int(kept[order[run_start[i]]])
        g = int(modes.group[row])
        problems.report(
            "malformed",
            modes.duplicate_reason,
            f"{path}: {modes.row_name(row)} (key {modes.group_label(g)}): duplicate of "
            f"{modes.row_name(earlier)} (same trajectory and probability): counted, not scored "
            "as another mode",
        )
    unique = order[~copy]
    bounds = np.flatnonzero(np.diff(group[unique])) + 1
    result: list[_GroupModes] = []
    for part in np.split(unique, bounds) if len(unique) else []:
        g = int(group[part[0]])
        prefix = f"{path}: {modes.group_where(g)} (key {modes.group_label(g)})"
        if len(part) > MAX_MODES:
            problems.report(
                "malformed",
                "too many modes",
                f"{prefix}: {modes.trajectory_field}: {len(part)} distinct modes, at most "
                f"{MAX_MODES} are scored (MAX_MODES){modes.too_many_hint(g)}",
            )
            continue
        normalised = _normalise(prob[part], prefix, modes.probability_field, problems)
        if normalised is None:
            continue
        result.append(_GroupModes(g, traj[part], *normalised))
    return result


# --- Argoverse 2 submission Parquet -------------------------------------------------------------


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


def _check_schema(path: Path, schema: pa.Schema) -> None:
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
        ("predicted_trajectory_x", _is_trajectory_type, "lists of numbers (list<double>)"),
        ("predicted_trajectory_y", _is_trajectory_type, "lists of numbers (list<double>)"),
    ]
    if SAMPLE_ID_COLUMN in schema.names:
        expected.append((SAMPLE_ID_COLUMN, _is_key_type, "strings (or integers)"))
    for name, ok, what in expected:
        t = schema.field(name).type
        if not ok(t):
            raise PredictionFileError(f"{path}: column {name!r}: expected {what}, got {t}")


def _read_parquet(path: Path, horizon: int, problems: ProblemLog) -> PredictionFile:
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except Exception as exc:
        raise PredictionFileError(f"{path}: cannot read as Parquet: {exc}") from exc
    _check_schema(path, schema)
    has_id = SAMPLE_ID_COLUMN in schema.names
    columns = [*AV2_SUBMISSION_COLUMNS, *([SAMPLE_ID_COLUMN] if has_id else [])]
    try:
        table = pq.read_table(path, columns=columns)
    except Exception as exc:
        raise PredictionFileError(f"{path}: cannot read as Parquet: {exc}") from exc
    n = table.num_rows
    if n == 0:
        raise PredictionFileError(f"no predictions in {path}: the file has no rows")

    def floats(name: str) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
        """Flattened values, per-row lengths (-1: null) and per-row 'holds a null value'."""
        col = table.column(name).cast(pa.large_list(pa.float64())).combine_chunks()
        lengths = pc.list_value_length(col).fill_null(-1).to_numpy().astype(np.int64)
        flat = pc.list_flatten(col)
        values = flat.to_numpy(zero_copy_only=False).astype(np.float64)
        nulls = np.concatenate([[0], np.cumsum(flat.is_null().to_numpy(zero_copy_only=False))])
        ends = np.cumsum(np.maximum(lengths, 0))
        starts = ends - np.maximum(lengths, 0)
        return values, lengths, (nulls[ends] - nulls[starts]) > 0

    xs, x_len, x_null = floats("predicted_trajectory_x")
    ys, y_len, y_null = floats("predicted_trajectory_y")
    prob_col = table.column("probability").cast(pa.float64())
    prob = prob_col.to_numpy().astype(np.float64)
    prob_null = prob_col.is_null().to_numpy()
    scen = table.column("scenario_id").to_pylist()
    track = table.column("track_id").to_pylist()
    ids = table.column(SAMPLE_ID_COLUMN).to_pylist() if has_id else [None] * n

    keys: dict[tuple[str, Hashable], int] = {}
    labels: list[str] = []
    group = np.empty(n, dtype=np.int64)
    keyless = 0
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
            keyless += 1
            continue
        else:
            key = ("scenario_track", (str(scen[i]), str(track[i])))
            label = f"({str(scen[i])!r}, {str(track[i])!r})"
        if key not in keys:
            keys[key] = len(keys)
            labels.append(label)
        group[i] = keys[key]

    steps = _most_common_steps(
        [int(v) for v in np.concatenate([x_len, y_len]) if v >= 0], horizon, path
    )
    row_problems: dict[int, tuple[int, str, str]] = {}
    flagged = (x_len != steps) | (y_len != steps) | x_null | y_null | prob_null
    for r in np.flatnonzero(flagged).tolist():
        if x_len[r] < 0 or y_len[r] < 0 or prob_null[r] or x_null[r] or y_null[r]:
            name = (
                "predicted_trajectory_x"
                if x_len[r] < 0 or x_null[r]
                else "predicted_trajectory_y"
                if y_len[r] < 0 or y_null[r]
                else "probability"
            )
            row_problems[r] = (_MISSING, name, "missing value (null)")
        else:
            name = "predicted_trajectory_x" if x_len[r] != steps else "predicted_trajectory_y"
            got = x_len[r] if x_len[r] != steps else y_len[r]
            detail = f"expected {steps} points (as the other rows), got {got}"
            row_problems[r] = (_LENGTH, name, detail)
    # Every row's points: rows with a problem get zeros (never read).
    good = np.ones(n, dtype=bool)
    good[list(row_problems)] = False
    good &= group >= 0
    x_start = np.cumsum(np.maximum(x_len, 0)) - np.maximum(x_len, 0)
    y_start = np.cumsum(np.maximum(y_len, 0)) - np.maximum(y_len, 0)
    traj = np.zeros((n, steps, 2), dtype=np.float64)
    offsets = np.arange(steps)
    traj[good, :, 0] = xs[x_start[good, None] + offsets]
    traj[good, :, 1] = ys[y_start[good, None] + offsets]

    key_list = list(keys)
    # Several windows of a log (AV2 sensor logs) share a scenario_id/track_id: their modes
    # land in one key, too many of them, or an ambiguous one (match_predictions says so too).
    hint = (
        f"; if the source has several windows per scenario_id/track_id (Argoverse 2 sensor "
        f"logs), a {SAMPLE_ID_COLUMN!r} column is needed to tell them apart"
    )
    keyed = np.flatnonzero(group >= 0)
    rows_of: dict[int, list[int]] = {}
    for row in keyed.tolist():
        rows_of.setdefault(int(group[row]), []).append(row)
    index = {row: j for j, row in enumerate(keyed.tolist())}
    modes = _Modes(
        group=group[keyed],
        trajectories=traj[keyed],
        probabilities=prob[keyed],
        problems={index[r]: p for r, p in row_problems.items() if r in index},
        row_name=lambda j: f"row {keyed[j]}",
        group_where=lambda g: _rows_label(rows_of[g]),
        group_label=lambda g: labels[g],
        trajectory_field="predicted_trajectory_x/y",
        probability_field="probability",
        duplicate_reason="duplicate row",
        too_many_hint=lambda g: "" if key_list[g][0] != "scenario_track" else hint,
    )
    entries: list[PredictionEntry] = []
    for gm in _group_modes(path, modes, problems):
        problems.normalised += gm.normalised
        entries.append(
            PredictionEntry(
                key_list[gm.group],
                labels[gm.group],
                _rows_label(rows_of[gm.group]),
                gm.trajectories,
                gm.probabilities,
            )
        )
    return PredictionFile(path, "av2-parquet", entries, n, len(keys), steps)


# --- nuScenes prediction-challenge JSON ---------------------------------------------------------


def _json_numbers(value: Any) -> NDArray[np.float64] | tuple[str, str]:
    """``value`` (nested lists of numbers) as a float64 array, or ``(problem, what is wrong)``.

    ``problem`` is ``"shape"``, ``"type"`` or ``"range"`` (a number beyond float64).

    JSON booleans and strings are not numbers (``true`` would otherwise be read as 1.0 and
    ``"0.5"`` as 0.5); a ragged nesting is a shape problem.
    """
    try:
        objects = np.array(value, dtype=object)
    except (ValueError, RecursionError) as exc:
        return "shape", f"not a regular array ({exc})"
    leaves = set(map(type, objects.ravel().tolist()))
    if leaves & {list, tuple}:
        return "shape", "nested lists of different lengths or depths"
    wrong = sorted(
        "null" if t is type(None) else t.__name__ for t in leaves if t not in (int, float)
    )
    if wrong:
        return "type", f"expected numbers, got {', '.join(wrong)}"
    try:
        return np.asarray(objects, dtype=np.float64)
    except OverflowError:
        return "range", "a number beyond the float64 range"


#: (field, problem of :func:`_json_numbers`) -> the reason it is counted under.
_JSON_REASONS = {
    ("prediction", "shape"): "wrong trajectory shape",
    ("prediction", "type"): "wrong type",
    ("prediction", "range"): _KEY_REASONS[_TRAJ_NOT_FINITE],
    ("probabilities", "shape"): "wrong probabilities shape",
    ("probabilities", "type"): "wrong type",
    ("probabilities", "range"): _KEY_REASONS[_PROB_NOT_FINITE],
}


def _json_key(item: dict[str, Any]) -> tuple[tuple[str, Hashable], str] | str:
    """The entry's key and label, or the name of the key field that is not a string."""
    names = [SAMPLE_ID_COLUMN] if SAMPLE_ID_COLUMN in item else ["instance", "sample"]
    for name in names:
        if isinstance(item[name], bool) or not isinstance(item[name], (str, int)):
            return name
    if SAMPLE_ID_COLUMN in item:
        sid = str(item[SAMPLE_ID_COLUMN])
        return ("sample_id", sid), repr(sid)
    inst, samp = str(item["instance"]), str(item["sample"])
    return ("instance_sample", (inst, samp)), f"({inst!r}, {samp!r})"


def _load_json(path: Path) -> Any:
    try:
        # bytes: json detects UTF-8 (with or without BOM), UTF-16 and UTF-32
        return json.loads(path.read_bytes())
    except RecursionError as exc:
        raise PredictionFileError(
            f"{path}: cannot read as JSON: nested more deeply than the parser allows (a "
            "prediction file is a list of entries whose prediction nests (M, T, 2))"
        ) from exc
    except (OSError, ValueError) as exc:
        raise PredictionFileError(f"{path}: cannot read as JSON: {exc}") from exc


def _read_json(path: Path, horizon: int, problems: ProblemLog) -> PredictionFile:
    data = _load_json(path)
    if isinstance(data, dict) and isinstance(data.get("predictions"), list):
        data = data["predictions"]
    if not isinstance(data, list):
        raise PredictionFileError(
            f"{path}: expected a JSON list of predictions (objects with {list(NUSCENES_FIELDS)}), "
            f"got {type(data).__name__}"
        )
    if not data:
        raise PredictionFileError(f"no predictions in {path}: the list is empty")
    parsed: list[tuple[int, tuple[str, Hashable], str, Any, Any]] = []
    all_keys: set[tuple[str, Hashable]] = set()
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise PredictionFileError(f"{path}: entry {i}: expected an object, got {item!r:.60}")
        required = ["prediction", "probabilities"]
        if SAMPLE_ID_COLUMN not in item:
            required = ["instance", "sample", *required]
        missing = [f for f in required if f not in item]
        if missing:
            raise PredictionFileError(
                f"{path}: entry {i}: missing fields {missing} (the nuScenes prediction format "
                f"has {list(NUSCENES_FIELDS)}, plus an optional {SAMPLE_ID_COLUMN!r})"
            )
        keyed = _json_key(item)
        if isinstance(keyed, str):
            problems.report(
                "malformed",
                "wrong type",
                f"{path}: entry {i}: {keyed}: expected a string, got {type(item[keyed]).__name__}",
            )
            continue
        key, label = keyed
        all_keys.add(key)
        traj = _json_numbers(item["prediction"])
        prob = _json_numbers(item["probabilities"])
        for name, value in (("prediction", traj), ("probabilities", prob)):
            if isinstance(value, tuple):
                problem, detail = value
                reason = _JSON_REASONS[name, problem]
                problems.report(
                    "malformed", reason, f"{path}: entry {i} (key {label}): {name}: {detail}"
                )
                break
        else:
            parsed.append((i, key, label, traj, prob))
    lengths = [p[3].shape[1] for p in parsed if p[3].ndim == 3]
    steps = _most_common_steps(lengths, horizon, path)
    shaped: list[tuple[int, tuple[str, Hashable], str, NDArray[np.float64], Any]] = []
    for i, key, label, traj, prob in parsed:
        prefix = f"{path}: entry {i} (key {label})"
        if traj.ndim != 3 or traj.shape[-1] != 2 or traj.shape[0] < 1:
            problems.report(
                "malformed",
                "wrong trajectory shape",
                f"{prefix}: prediction: expected shape (M, {steps}, 2), got {traj.shape}",
            )
        elif traj.shape[1] != steps:
            problems.report(
                "malformed",
                "wrong trajectory length",
                f"{prefix}: prediction: expected {steps} points, got {traj.shape[1]}",
            )
        elif prob.shape != (traj.shape[0],):
            problems.report(
                "malformed",
                "wrong probabilities shape",
                f"{prefix}: probabilities: expected {traj.shape[0]} values (one per mode), got "
                f"shape {prob.shape}",
            )
        else:
            shaped.append((i, key, label, traj, prob))
    counts = [len(s[4]) for s in shaped]
    entry_of = np.repeat(np.arange(len(shaped)), counts)
    mode_of = np.concatenate([np.arange(c) for c in counts]) if shaped else np.zeros(0, int)
    modes = _Modes(
        group=entry_of.astype(np.int64),
        trajectories=(
            np.concatenate([s[3] for s in shaped]) if shaped else np.zeros((0, steps, 2))
        ),
        probabilities=np.concatenate([s[4] for s in shaped]) if shaped else np.zeros(0),
        problems={},
        row_name=lambda j: f"mode {mode_of[j]}",
        group_where=lambda g: f"entry {shaped[g][0]}",
        group_label=lambda g: shaped[g][2],
        trajectory_field="prediction",
        probability_field="probabilities",
        duplicate_reason="duplicate mode",
        too_many_hint=lambda g: "",
    )
    by_key: dict[tuple[str, Hashable], list[_GroupModes]] = {}
    for gm in _group_modes(path, modes, problems):
        by_key.setdefault(shaped[gm.group][1], []).append(gm)
    entries: list[PredictionEntry] = []
    for key, found in by_key.items():
        first = found[0]
        i, _, label, _, _ = shaped[first.group]
        others = found[1:]
        if any(
            not (
                np.array_equal(o.trajectories, first.trajectories)
                and np.array_equal(o.probabilities, first.probabilities)
            )
            for o in others
        ):
            where = ", ".join(str(shaped[o.group][0]) for o in found)
            problems.report(
                "malformed",
                "conflicting entries",
                f"{path}: entries {where} (key {label}): instance/sample: {len(found)} different "
                "predictions for one key (the format gives a key one entry): left out",
            )
            continue
        for o in others:
            problems.report(
                "malformed",
                "duplicate entry",
                f"{path}: entry {shaped[o.group][0]} (key {label}): duplicate of entry {i}: "
                "counted, not scored again",
            )
        problems.normalised += first.normalised
        entries.append(
            PredictionEntry(key, label, f"entry {i}", first.trajectories, first.probabilities)
        )
    return PredictionFile(path, "nuscenes-json", entries, len(data), len(all_keys), steps)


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
    fmt = _format_of(p)
    if fmt == "av2-parquet":
        return _read_parquet(p, horizon, problems)
    return _read_json(p, horizon, problems)


def sample_keys(scenario_id: str, track_id: str, sample_id: str) -> list[tuple[str, Hashable]]:
    """The keys under which a prediction file may address one sample."""
    keys: list[tuple[str, Hashable]] = [
        ("sample_id", sample_id),
        ("scenario_track", (scenario_id, track_id)),
    ]
    m = _NUSCENES_ID.match(scenario_id)
    if m and m.group("instance") == track_id:
        keys.append(("instance_sample", (m.group("instance"), m.group("sample"))))
    return keys


def _out_of_range(entry: PredictionEntry, origin: NDArray[np.float64]) -> float:
    """The largest ``|coordinate - origin|`` of an entry (metres, per axis)."""
    return float(np.abs(entry.trajectories - origin).max())


def match_predictions(
    predictions: PredictionFile,
    samples: Sequence[tuple[str, str, str]],
    problems: ProblemLog,
    origins: NDArray[np.float64] | None = None,
) -> dict[int, PredictionEntry]:
    """Match entries to samples; count every entry and sample left without a partner.

    Args:
        predictions: the file's entries.
        samples: ``(scenario_id, track_id, sample_id)`` of each sample.
        problems: where unmatched entries and samples are counted (or raised).
        origins: optional ``(N, 2)`` world positions of the samples' agent frames: an entry
            with a coordinate farther than :data:`~ontrack._validation.COORDINATE_RANGE` from
            its sample's origin is ``coordinate out of range`` (malformed, left out).

    Returns:
        Sample index -> its entry.
    """
    index: dict[tuple[str, Hashable], list[int]] = {}
    for i, (scen, track, sid) in enumerate(samples):
        for key in sample_keys(scen, track, sid):
            index.setdefault(key, []).append(i)
    matched: dict[int, PredictionEntry] = {}
    path = predictions.path
    for entry in predictions.entries:
        hits = index.get(entry.key, [])
        if not hits:
            kind = {
                "sample_id": "sample_id not in the data",
                "scenario_track": "scenario_id/track_id not in the data",
                "instance_sample": "instance/sample not in the data",
            }[entry.key[0]]
            problems.report(
                "predictions_without_sample",
                kind,
                f"{path}: {entry.where} (key {entry.label}): no sample of the data has this key",
            )
            continue
        if len(hits) > 1:
            problems.report(
                "predictions_without_sample",
                "ambiguous key",
                f"{path}: {entry.where} (key {entry.label}): {len(hits)} samples (windows of a "
                f"log) have this key; add a {SAMPLE_ID_COLUMN!r} column: it is needed to tell "
                "them apart (`ontrack data export` writes it)",
            )
            continue
        if hits[0] in matched:
            problems.report(
                "malformed",
                "duplicate key",
                f"{path}: {entry.where} (key {entry.label}): sample {samples[hits[0]][2]!r} "
                f"already has predictions from {matched[hits[0]].where}",
            )
            continue
        if origins is not None:
            reach = _out_of_range(entry, origins[hits[0]])
            if reach > COORDINATE_RANGE:
                problems.report(
                    "malformed",
                    "coordinate out of range",
                    f"{path}: {entry.where} (key {entry.label}): {predictions.trajectory_field}: "
                    f"a coordinate {reach:.3g} m from the sample's origin; at most "
                    f"{COORDINATE_RANGE:g} m is scored",
                )
                continue
        matched[hits[0]] = entry
    for i, (_, _, sid) in enumerate(samples):
        if i not in matched:
            problems.report(
                "samples_without_prediction",
                "no prediction in the file",
                f"{path}: sample {sid!r}: no prediction",
            )
    return matched
