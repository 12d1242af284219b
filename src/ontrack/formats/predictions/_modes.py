"""The checks every format shares: a file's candidate modes, checked, de-duplicated and ordered.

A format reads its rows (Parquet) or the modes of its entries (JSON) into :class:`RowModes`,
one row per mode, each in a group (a key, or a JSON entry), and :func:`group_modes` returns the
distinct modes of every group that is scored, counting what it leaves out:

- a group with a row that has a problem is left out once, under the first reason of
  :data:`KEY_REASONS` (in the order they are checked, whatever the order of its rows);
- a row identical to another one of its group (same trajectory and probability) is a duplicate:
  counted, never an extra mode;
- a group with more than :data:`~ontrack.formats.predictions.entries.MAX_MODES` distinct modes
  is left out (``too many modes``);
- probabilities summing to 0 leave the group out; a sum that differs from 1 by more than
  :data:`~ontrack.formats.evaluation.files.PROBABILITY_TOLERANCE` is normalised (counted, an
  error with ``strict``).

The distinct modes of a group come in the canonical order: probability descending, ties by the
trajectories compared point by point (``x`` then ``y`` of the first point, then of the
second, ...), so that the order of the rows never changes a score or a per-mode column.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ontrack.formats.evaluation.files import PROBABILITY_TOLERANCE
from ontrack.formats.predictions.entries import MAX_MODES
from ontrack.formats.predictions.problems import PredictionFileError, ProblemLog

__all__ = [
    "KEY_REASONS",
    "LENGTH",
    "MISSING",
    "PROB_NOT_FINITE",
    "TRAJ_NOT_FINITE",
    "GroupModes",
    "RowModes",
    "group_modes",
    "most_common_steps",
    "rows_label",
]

#: Reasons that leave a whole key out, in the order they are checked: a key with several
#: problems is counted once, under the first of them (whatever the order of its rows).
MISSING, LENGTH, TRAJ_NOT_FINITE, PROB_NOT_FINITE, NEGATIVE = range(1, 6)
KEY_REASONS = {
    MISSING: "missing value",
    LENGTH: "wrong trajectory length",
    TRAJ_NOT_FINITE: "non-finite trajectory",
    PROB_NOT_FINITE: "non-finite probability",
    NEGATIVE: "negative probability",
}

#: A code above every reason: the group has no problem.
_NO_PROBLEM = len(KEY_REASONS) + 1


@dataclass(frozen=True)
class RowModes:
    """Candidate modes of a file, one row per mode, each in a group (a key, or a JSON entry).

    Attributes:
        group: ``(n,)`` group of each row (``0 .. G-1``, numbered by first appearance).
        trajectories: ``(n, T, 2)``; anything where ``problems`` holds the row.
        probabilities: ``(n,)``.
        problems: row -> (a :data:`KEY_REASONS` code, field, what is wrong) found while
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

    def prefix(self, path: Path, group: int) -> str:
        """``"{path}: {rows or entry} (key {label})"``, the start of a group's messages."""
        return f"{path}: {self.group_where(group)} (key {self.group_label(group)})"


@dataclass(frozen=True)
class GroupModes:
    """The distinct modes of one group, in the canonical order."""

    group: int
    trajectories: NDArray[np.float64]
    probabilities: NDArray[np.float64]
    normalised: bool


def allowed_steps(horizon: int) -> list[int]:
    """Trajectory lengths that cover a ``horizon``-step future: its divisors."""
    return [t for t in range(1, horizon + 1) if horizon % t == 0]


def most_common_steps(lengths: Sequence[int], horizon: int, path: Path) -> int:
    """The most common valid trajectory length of a file (ties: the longer).

    Raises:
        PredictionFileError: if no length is ``horizon`` or a divisor of it.
    """
    allowed = set(allowed_steps(horizon))
    counts = Counter(n for n in lengths if n in allowed)
    if not counts:
        seen = sorted(set(lengths))[:5]
        raise PredictionFileError(
            f"{path}: wrong trajectory length: no trajectory has {horizon} points (the samples' "
            f"future) or a divisor of it (a coarser rate over the same horizon); got {seen}"
        )
    return max(counts, key=lambda n: (counts[n], n))


def rows_label(rows: Sequence[int]) -> str:
    """``row 3``, ``rows 6-11`` (contiguous) or ``rows 2, 9, 14 and 3 more``."""
    if len(rows) == 1:
        return f"row {rows[0]}"
    if rows[-1] - rows[0] == len(rows) - 1:
        return f"rows {rows[0]}-{rows[-1]}"
    shown = ", ".join(str(r) for r in rows[:3])
    return f"rows {shown}" + (f" and {len(rows) - 3} more" if len(rows) > 3 else "")


def _row_codes(modes: RowModes) -> NDArray[np.int64]:
    """``(n,)`` the first problem of each row (a :data:`KEY_REASONS` code), 0 for none."""
    n = len(modes.group)
    code = np.zeros(n, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        finite_traj = np.isfinite(modes.trajectories).all(axis=(1, 2))
        negative = modes.probabilities < 0
    code[negative] = NEGATIVE
    code[~np.isfinite(modes.probabilities)] = PROB_NOT_FINITE
    code[~finite_traj] = TRAJ_NOT_FINITE
    for row, (reason, _, _) in modes.problems.items():
        code[row] = reason
    return code


def _value_detail(modes: RowModes, code: int, row: int) -> tuple[str, str]:
    if code in (MISSING, LENGTH):
        _, name, detail = modes.problems[row]
        return name, detail
    if code == TRAJ_NOT_FINITE:
        return modes.trajectory_field, "NaN or inf value"
    if code == PROB_NOT_FINITE:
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


def _kept_rows(path: Path, modes: RowModes, problems: ProblemLog) -> NDArray[np.int64]:
    """The rows of the groups without a problem; each other group is counted once.

    A group is counted under its first reason (:data:`KEY_REASONS` order), naming the first of
    its rows with that reason.
    """
    code = _row_codes(modes)
    worst = np.full(int(modes.group.max()) + 1, _NO_PROBLEM, dtype=np.int64)
    bad = code > 0
    np.minimum.at(worst, modes.group[bad], code[bad])
    for refused in np.flatnonzero(worst < _NO_PROBLEM).tolist():
        reason = int(worst[refused])
        row = int(np.flatnonzero((modes.group == refused) & (code == reason))[0])
        name, detail = _value_detail(modes, reason, row)
        problems.report(
            "malformed",
            KEY_REASONS[reason],
            f"{modes.prefix(path, refused)}: {modes.row_name(row)}: {name}: {detail}",
        )
    return np.flatnonzero(worst[modes.group] == _NO_PROBLEM)


def _report_copies(
    path: Path,
    modes: RowModes,
    kept: NDArray[np.int64],
    order: NDArray[np.int64],
    copy: NDArray[np.bool_],
    problems: ProblemLog,
) -> None:
    """Count every copy of a row (``order`` / ``copy`` of the ``kept`` rows), naming its first."""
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


def group_modes(path: Path, modes: RowModes, problems: ProblemLog) -> list[GroupModes]:
    """Check, de-duplicate and order the modes of every group (counting what is left out).

    Returns:
        The groups that are scored, by group number.
    """
    if len(modes.group) == 0:
        return []
    kept = _kept_rows(path, modes, problems)
    group = modes.group[kept]
    traj = modes.trajectories[kept] + 0.0  # -0.0 -> 0.0: equal values, one order
    prob = modes.probabilities[kept] + 0.0
    order, copy = _canonical_order(group, traj.reshape(len(kept), 2 * traj.shape[1]), prob)
    _report_copies(path, modes, kept, order, copy, problems)
    unique = order[~copy]
    bounds = np.flatnonzero(np.diff(group[unique])) + 1
    result: list[GroupModes] = []
    for part in np.split(unique, bounds) if len(unique) else []:
        g = int(group[part[0]])
        prefix = modes.prefix(path, g)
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
        result.append(GroupModes(g, traj[part], *normalised))
    return result
