"""The nuScenes prediction-challenge JSON (plus ontrack's optional ``sample_id`` key field).

A list of ``{"instance", "sample", "prediction" (M, T, 2), "probabilities" (M,)}`` in world
coordinates (metres; see :data:`~ontrack.formats.evaluation.files.NUSCENES_FIELDS`), or an
object whose ``"predictions"`` is that list; an optional ``"sample_id"`` keys samples without
tokens. A sample made from the nuScenes prediction sample ``scene-XXXX_<instance>_<sample>``
(its scenario id) of the target ``<instance>`` (its track id) has the key
``(instance, sample)`` (:func:`nuscenes_key`). The format gives a key one entry: a copy of an
entry is a ``duplicate entry`` (counted, left out), two different entries of one key are
``conflicting entries`` (the key is left out); a copy of a mode within an entry is a
``duplicate mode``.

Types: JSON booleans and strings are not numbers (a ``true`` or a ``"0.5"`` is a ``wrong type``
entry); a ragged nesting is a wrong shape; a key field must be a string or an integer.
"""

from __future__ import annotations

import json
import re
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ontrack.formats.evaluation.files import NUSCENES_FIELDS, SAMPLE_ID_COLUMN
from ontrack.formats.predictions._modes import (
    KEY_REASONS,
    PROB_NOT_FINITE,
    TRAJ_NOT_FINITE,
    GroupModes,
    RowModes,
    group_modes,
    most_common_steps,
)
from ontrack.formats.predictions.entries import (
    TRAJECTORY_FIELDS,
    PredictionEntry,
    PredictionFile,
    PredictionFormat,
)
from ontrack.formats.predictions.problems import PredictionFileError, ProblemLog

if TYPE_CHECKING:
    import os

__all__ = ["NuScenesPredictions", "nuscenes_key"]

_NUSCENES_ID = re.compile(r"^scene-\d+_(?P<instance>[^_/]+)_(?P<sample>[^_/]+)$")

#: (field, problem of :func:`_json_numbers`) -> the reason it is counted under.
_JSON_REASONS = {
    ("prediction", "shape"): "wrong trajectory shape",
    ("prediction", "type"): "wrong type",
    ("prediction", "range"): KEY_REASONS[TRAJ_NOT_FINITE],
    ("probabilities", "shape"): "wrong probabilities shape",
    ("probabilities", "type"): "wrong type",
    ("probabilities", "range"): KEY_REASONS[PROB_NOT_FINITE],
}

#: An entry read: (its index in the list, key, label, trajectories, probabilities).
_Parsed = tuple[int, tuple[str, Hashable], str, Any, Any]


def nuscenes_key(scenario_id: str, track_id: str) -> tuple[str, str] | None:
    """``(instance, sample)`` of a sample made from a nuScenes prediction sample, else None.

    The scenario id is ``scene-XXXX_<instance>_<sample>`` and the target is ``<instance>``.
    """
    m = _NUSCENES_ID.match(scenario_id)
    if m and m.group("instance") == track_id:
        return m.group("instance"), m.group("sample")
    return None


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


def _parse_entry(
    path: Path, i: int, item: Any, problems: ProblemLog, keys: set[tuple[str, Hashable]]
) -> _Parsed | None:
    """One entry's key and numbers; None (counted) for a key or numbers of the wrong type.

    The entry's key goes to ``keys`` when it has the right type (whatever its numbers).

    Raises:
        PredictionFileError: for an entry that is not an object or misses a field.
    """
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
        return None
    key, label = keyed
    keys.add(key)
    traj = _json_numbers(item["prediction"])
    prob = _json_numbers(item["probabilities"])
    for name, value in (("prediction", traj), ("probabilities", prob)):
        if isinstance(value, tuple):
            problem, detail = value
            problems.report(
                "malformed",
                _JSON_REASONS[name, problem],
                f"{path}: entry {i} (key {label}): {name}: {detail}",
            )
            return None
    return i, key, label, traj, prob


def _shape_problem(traj: Any, prob: Any, steps: int) -> tuple[str, str] | None:
    """(reason, field: what is wrong) of an entry whose arrays do not fit ``steps``."""
    if traj.ndim != 3 or traj.shape[-1] != 2 or traj.shape[0] < 1:
        return "wrong trajectory shape", (
            f"prediction: expected shape (M, {steps}, 2), got {traj.shape}"
        )
    if traj.shape[1] != steps:
        return "wrong trajectory length", (
            f"prediction: expected {steps} points, got {traj.shape[1]}"
        )
    if prob.shape != (traj.shape[0],):
        return "wrong probabilities shape", (
            f"probabilities: expected {traj.shape[0]} values (one per mode), got shape {prob.shape}"
        )
    return None


def _entry_modes(shaped: list[_Parsed], steps: int, format: PredictionFormat) -> RowModes:
    """The modes of the entries, one row per mode, each entry a group."""
    counts = [len(s[4]) for s in shaped]
    entry_of = np.repeat(np.arange(len(shaped)), counts)
    mode_of = np.concatenate([np.arange(c) for c in counts]) if shaped else np.zeros(0, int)
    return RowModes(
        group=entry_of.astype(np.int64),
        trajectories=(
            np.concatenate([s[3] for s in shaped]) if shaped else np.zeros((0, steps, 2))
        ),
        probabilities=np.concatenate([s[4] for s in shaped]) if shaped else np.zeros(0),
        problems={},
        row_name=lambda j: f"mode {mode_of[j]}",
        group_where=lambda g: f"entry {shaped[g][0]}",
        group_label=lambda g: shaped[g][2],
        trajectory_field=TRAJECTORY_FIELDS[format],
        probability_field="probabilities",
        duplicate_reason="duplicate mode",
        too_many_hint=lambda g: "",
    )


def _one_entry_per_key(
    path: Path, shaped: list[_Parsed], groups: list[GroupModes], problems: ProblemLog
) -> list[PredictionEntry]:
    """One entry per key: copies of an entry are counted, different entries leave it out."""
    by_key: dict[tuple[str, Hashable], list[GroupModes]] = {}
    for gm in groups:
        by_key.setdefault(shaped[gm.group][1], []).append(gm)
    entries: list[PredictionEntry] = []
    for key, found in by_key.items():
        first, others = found[0], found[1:]
        i, _, label, _, _ = shaped[first.group]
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
    return entries


@dataclass(frozen=True)
class NuScenesPredictions:
    """A nuScenes prediction-challenge JSON: its list of entries as parsed (module docs).

    Read one with :meth:`from_file`, write one with :meth:`to_file`, validate its entries into
    the entries to score with :meth:`validate`.

    Attributes:
        items: the entries (objects with the
            :data:`~ontrack.formats.evaluation.files.NUSCENES_FIELDS`, optionally
            ``sample_id``), not yet checked one by one.
        path: the file it was read from (None for entries built in memory); messages name it.
    """

    items: list[Any]
    path: Path | None = None

    format: ClassVar[PredictionFormat] = "nuscenes-json"
    suffixes: ClassVar[tuple[str, ...]] = (".json",)

    @property
    def source(self) -> Path:
        """The file, as messages name it (``<entries>`` for entries built in memory)."""
        return self.path if self.path is not None else Path("<entries>")

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> NuScenesPredictions:
        """Read the file's list of entries (a list, or an object's ``"predictions"`` list).

        Raises:
            PredictionFileError: for a file that is not JSON (or nests too deeply for the
                parser), is not a list of entries, or whose list is empty.
        """
        p = Path(path)
        data = _load_json(p)
        if isinstance(data, dict) and isinstance(data.get("predictions"), list):
            data = data["predictions"]
        if not isinstance(data, list):
            raise PredictionFileError(
                f"{p}: expected a JSON list of predictions (objects with "
                f"{list(NUSCENES_FIELDS)}), got {type(data).__name__}"
            )
        if not data:
            raise PredictionFileError(f"no predictions in {p}: the list is empty")
        return cls(data, p)

    def to_file(self, path: str | os.PathLike[str]) -> None:
        """Write the entries as a JSON list, atomically (a temporary file renamed into place).

        The entries must be JSON as they are (lists and numbers: ``ndarray.tolist()``). The
        caller owns ``path`` (a claimed output directory, or
        :func:`ontrack.io.claim_output_file`).

        Raises:
            TypeError: for an entry that is not JSON-able (naming the type).
            ValueError: for a NaN or infinite number (JSON has none).
        """
        from ontrack.io import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.items, allow_nan=False))

    def validate(self, horizon: int, problems: ProblemLog) -> PredictionFile:
        """Check, key, de-duplicate and order the entries (module docs).

        Args:
            horizon: the samples' future steps; trajectories have ``horizon`` points or a
                divisor of it (the most common valid length of the file; other lengths are
                malformed).
            problems: where malformed entries are counted (or raised with ``strict``).

        Raises:
            PredictionFileError: for an entry that is not an object or misses a field, no
                usable trajectory length, and (``strict``) any malformed entry.
        """
        path = self.source
        parsed: list[_Parsed] = []
        all_keys: set[tuple[str, Hashable]] = set()
        for i, item in enumerate(self.items):
            entry = _parse_entry(path, i, item, problems, all_keys)
            if entry is not None:
                parsed.append(entry)
        lengths = [p[3].shape[1] for p in parsed if p[3].ndim == 3]
        steps = most_common_steps(lengths, horizon, path)
        shaped: list[_Parsed] = []
        for entry in parsed:
            wrong = _shape_problem(entry[3], entry[4], steps)
            if wrong is None:
                shaped.append(entry)
                continue
            reason, detail = wrong
            prefix = f"{path}: entry {entry[0]} (key {entry[2]})"
            problems.report("malformed", reason, f"{prefix}: {detail}")
        groups = group_modes(path, _entry_modes(shaped, steps, self.format), problems)
        entries = _one_entry_per_key(path, shaped, groups, problems)
        return PredictionFile(path, self.format, entries, len(self.items), len(all_keys), steps)
