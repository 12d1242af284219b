"""Prediction files: read the Argoverse 2 submission Parquet and the nuScenes JSON, match keys.

Formats (world frame, metres; see :mod:`ontrack.evaluation.schema`):

- Argoverse 2 submission Parquet: one row per mode with ``scenario_id``, ``track_id``,
  ``probability``, ``predicted_trajectory_x`` and ``predicted_trajectory_y`` (lists of ``T``
  floats); an optional ``sample_id`` column keys sliding windows of logs (several samples share
  a ``(scenario_id, track_id)`` there). The rows of one key must be contiguous (every
  submission writer groups them): a key whose rows come in two separate blocks is a
  *duplicate key*.
- nuScenes prediction-challenge JSON: a list of ``{"instance", "sample", "prediction" (M, T, 2),
  "probabilities" (M,)}``; an optional ``"sample_id"`` keys samples without tokens. A sample
  made from the nuScenes prediction sample ``scene-XXXX_<instance>_<sample>`` (its scenario id)
  of the target ``<instance>`` (its track id) has the key ``(instance, sample)``.

Problems are handled by a :class:`ProblemLog`: a file that cannot be read at all (not found,
missing columns or fields, not a list) raises :class:`PredictionFileError` at once; a malformed
row or entry (wrong trajectory length, NaN/inf, negative probabilities, probabilities summing to
0, a duplicate key) and every unmatched key are counted by reason and left out, or raise with
``strict``. Messages name the file, the row (or entry) and key, and the field. Probabilities
whose sum differs from 1 by more than :data:`~ontrack.evaluation.schema.PROBABILITY_TOLERANCE`
are normalised and counted (an error with ``strict``). Different mode counts across samples are
allowed and reported (``mode_counts``).
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ontrack.evaluation.schema import (
    AV2_SUBMISSION_COLUMNS,
    NUSCENES_FIELDS,
    PROBABILITY_TOLERANCE,
    SAMPLE_ID_COLUMN,
)

__all__ = [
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

_NUSCENES_ID = re.compile(r"^scene-\d+_(?P<instance>[^_/]+)_(?P<sample>[^_/]+)$")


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
        where: the first row (Parquet) or entry (JSON) of the key, for messages.
        trajectories: ``(M, T, 2)`` float64 world coordinates.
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
        entries: one per valid key, in file order.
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


def _check_entry(
    path: Path,
    where: str,
    label: str,
    traj: NDArray[np.float64],
    prob: NDArray[np.float64],
    steps: int,
    problems: ProblemLog,
    traj_field: str,
    prob_field: str,
) -> NDArray[np.float64] | None:
    """Validate one key's arrays; return normalised probabilities, or None if left out."""
    prefix = f"{path}: {where} (key {label})"
    if traj.shape[1] != steps:
        problems.report(
            "malformed",
            "wrong trajectory length",
            f"{prefix}: {traj_field}: expected {steps} points, got {traj.shape[1]}",
        )
        return None
    if not np.isfinite(traj).all():
        problems.report(
            "malformed", "non-finite trajectory", f"{prefix}: {traj_field}: NaN or inf value"
        )
        return None
    if not np.isfinite(prob).all():
        problems.report(
            "malformed", "non-finite probability", f"{prefix}: {prob_field}: NaN or inf value"
        )
        return None
    if (prob < 0).any():
        problems.report(
            "malformed",
            "negative probability",
            f"{prefix}: {prob_field}: negative value {float(prob.min())}",
        )
        return None
    total = float(prob.sum())
    if total <= 0:
        problems.report(
            "malformed",
            "probabilities sum to 0",
            f"{prefix}: {prob_field}: all probabilities are 0",
        )
        return None
    if abs(total - 1.0) > PROBABILITY_TOLERANCE:
        if problems.strict:
            raise PredictionFileError(
                f"{prefix}: {prob_field}: probabilities sum to {total:.6g}, not 1 (--strict)"
            )
        problems.normalised += 1
        return prob / total
    return prob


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


def _read_parquet(path: Path, horizon: int, problems: ProblemLog) -> PredictionFile:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:
        raise PredictionFileError(f"{path}: cannot read as Parquet: {exc}") from exc
    missing = [c for c in AV2_SUBMISSION_COLUMNS if c not in table.column_names]
    if missing:
        raise PredictionFileError(
            f"{path}: missing columns {missing} (the Argoverse 2 submission schema has "
            f"{list(AV2_SUBMISSION_COLUMNS)}, plus an optional {SAMPLE_ID_COLUMN!r})"
        )
    n = table.num_rows
    has_id = SAMPLE_ID_COLUMN in table.column_names

    def strings(name: str) -> list[Any]:
        values: list[Any] = table.column(name).to_pylist()
        return values

    def lists(name: str) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        col = table.column(name).combine_chunks()
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        lengths = np.nan_to_num(lengths.astype(np.float64), nan=-1).astype(np.int64)
        values = pc.list_flatten(col).to_numpy(zero_copy_only=False).astype(np.float64)
        return values, lengths

    scen, track = strings("scenario_id"), strings("track_id")
    ids = strings(SAMPLE_ID_COLUMN) if has_id else None
    prob_col = table.column("probability").to_numpy(zero_copy_only=False)
    prob_all = np.asarray(prob_col, dtype=np.float64)
    xs, x_len = lists("predicted_trajectory_x")
    ys, y_len = lists("predicted_trajectory_y")
    x_start = np.concatenate([[0], np.cumsum(np.maximum(x_len, 0))])
    y_start = np.concatenate([[0], np.cumsum(np.maximum(y_len, 0))])

    def key_of(i: int) -> tuple[tuple[str, Hashable], str]:
        if ids is not None and ids[i] is not None:
            return ("sample_id", str(ids[i])), repr(str(ids[i]))
        k = (str(scen[i]), str(track[i]))
        return ("scenario_track", k), f"({k[0]!r}, {k[1]!r})"

    # contiguous blocks of rows per key
    blocks: list[tuple[int, int]] = []
    start = 0
    keys = [key_of(i) for i in range(n)]
    for i in range(1, n + 1):
        if i == n or keys[i][0] != keys[start][0]:
            blocks.append((start, i))
            start = i
    steps = _most_common_steps(
        [int(v) for v in np.concatenate([x_len, y_len]) if v >= 0], horizon, path
    )
    entries: list[PredictionEntry] = []
    seen: dict[tuple[str, Hashable], int] = {}
    for lo, hi in blocks:
        key, label = keys[lo]
        where = f"rows {lo}-{hi - 1}" if hi - lo > 1 else f"row {lo}"
        if key in seen:
            problems.report(
                "malformed",
                "duplicate key",
                f"{path}: {where} (key {label}): scenario_id/track_id"
                + ("/sample_id" if has_id else "")
                + f": duplicate key, its rows also start at row {seen[key]} (the rows of one "
                "key must be contiguous, one per mode)",
            )
            continue
        seen[key] = lo
        bad = None
        for r in range(lo, hi):
            if x_len[r] < 0 or y_len[r] < 0:
                bad = (r, "predicted_trajectory_x" if x_len[r] < 0 else "predicted_trajectory_y")
                problems.report(
                    "malformed",
                    "missing value",
                    f"{path}: row {r} (key {label}): {bad[1]}: missing value (null)",
                )
                break
            if x_len[r] != y_len[r] or x_len[r] != steps:
                name = "predicted_trajectory_x" if x_len[r] != steps else "predicted_trajectory_y"
                got = x_len[r] if x_len[r] != steps else y_len[r]
                problems.report(
                    "malformed",
                    "wrong trajectory length",
                    f"{path}: row {r} (key {label}): {name}: expected {steps} points "
                    f"(as the other rows), got {got}",
                )
                bad = (r, name)
                break
        if bad is not None:
            continue
        traj = np.stack(
            [
                np.stack(
                    [xs[x_start[r] : x_start[r] + steps], ys[y_start[r] : y_start[r] + steps]], -1
                )
                for r in range(lo, hi)
            ]
        )
        prob = prob_all[lo:hi]
        checked = _check_entry(
            path, where, label, traj, prob, steps, problems,
            "predicted_trajectory_x/y", "probability",
        )  # fmt: skip
        if checked is not None:
            entries.append(PredictionEntry(key, label, where, traj, checked))
    return PredictionFile(path, "av2-parquet", entries, n, len(seen), steps)


def _read_json(path: Path, horizon: int, problems: ProblemLog) -> PredictionFile:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise PredictionFileError(f"{path}: cannot read as JSON: {exc}") from exc
    if isinstance(data, dict) and isinstance(data.get("predictions"), list):
        data = data["predictions"]
    if not isinstance(data, list):
        raise PredictionFileError(
            f"{path}: expected a JSON list of predictions (objects with {list(NUSCENES_FIELDS)}), "
            f"got {type(data).__name__}"
        )
    parsed: list[tuple[int, tuple[str, Hashable], str, Any, Any]] = []
    lengths: list[int] = []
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
        if SAMPLE_ID_COLUMN in item:
            key: tuple[str, Hashable] = ("sample_id", str(item[SAMPLE_ID_COLUMN]))
            label = repr(str(item[SAMPLE_ID_COLUMN]))
        else:
            inst, samp = str(item["instance"]), str(item["sample"])
            key, label = ("instance_sample", (inst, samp)), f"({inst!r}, {samp!r})"
        parsed.append((i, key, label, item["prediction"], item["probabilities"]))
        try:
            arr = np.asarray(item["prediction"], dtype=np.float64)
            if arr.ndim == 3:
                lengths.append(arr.shape[1])
        except (TypeError, ValueError):
            pass
    steps = _most_common_steps(lengths, horizon, path)
    entries: list[PredictionEntry] = []
    seen: dict[tuple[str, Hashable], int] = {}
    for i, key, label, pred, probs in parsed:
        where = f"entry {i}"
        if key in seen:
            problems.report(
                "malformed",
                "duplicate key",
                f"{path}: {where} (key {label}): instance/sample: duplicate key, also entry "
                f"{seen[key]}",
            )
            continue
        seen[key] = i
        try:
            traj = np.asarray(pred, dtype=np.float64)
            prob = np.asarray(probs, dtype=np.float64)
        except (TypeError, ValueError):
            problems.report(
                "malformed",
                "not numeric",
                f"{path}: {where} (key {label}): prediction/probabilities: not numeric arrays",
            )
            continue
        if traj.ndim != 3 or traj.shape[-1] != 2 or traj.shape[0] < 1:
            problems.report(
                "malformed",
                "wrong trajectory shape",
                f"{path}: {where} (key {label}): prediction: expected shape (M, {steps}, 2), "
                f"got {traj.shape}",
            )
            continue
        if prob.shape != (traj.shape[0],):
            problems.report(
                "malformed",
                "wrong probabilities shape",
                f"{path}: {where} (key {label}): probabilities: expected {traj.shape[0]} values "
                f"(one per mode), got shape {prob.shape}",
            )
            continue
        checked = _check_entry(
            path, where, label, traj, prob, steps, problems, "prediction", "probabilities"
        )
        if checked is not None:
            entries.append(PredictionEntry(key, label, where, traj, checked))
    return PredictionFile(path, "nuscenes-json", entries, len(data), len(seen), steps)


def read_predictions(
    path: str | os.PathLike[str], horizon: int, problems: ProblemLog
) -> PredictionFile:
    """Read and validate a prediction file (format from the suffix: .parquet or .json).

    Args:
        path: the file.
        horizon: the samples' future steps; trajectories have ``horizon`` points or a divisor
            of it (the most common valid length of the file; other lengths are malformed).
        problems: where malformed rows are counted (or raised with ``strict``).

    Raises:
        FileNotFoundError: if the file does not exist.
        PredictionFileError: for a file that cannot be read, missing columns or fields, no
            usable trajectory length, or (``strict``) any malformed row.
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


def match_predictions(
    predictions: PredictionFile,
    samples: Sequence[tuple[str, str, str]],
    problems: ProblemLog,
) -> dict[int, PredictionEntry]:
    """Match entries to samples; count every entry and sample left without a partner.

    Args:
        predictions: the file's entries.
        samples: ``(scenario_id, track_id, sample_id)`` of each sample.
        problems: where unmatched entries and samples are counted (or raised).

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
                f"log) have this key; add a {SAMPLE_ID_COLUMN!r} column",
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
        matched[hits[0]] = entry
    for i, (_, _, sid) in enumerate(samples):
        if i not in matched:
            problems.report(
                "samples_without_prediction",
                "no prediction in the file",
                f"{path}: sample {sid!r}: no prediction",
            )
    return matched
