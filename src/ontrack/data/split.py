"""Train / validation / test split by recording, and a training run's split for evaluation.

Samples are split **by recording**, never by window: every sample carries a split key
(:func:`~ontrack.data.samples.split_key`: the nuScenes scene, the Argoverse 2 log or scenario,
the synthetic seed), and a keyed hash of it decides the side, so all windows of one recording
land on the same side and the assignment does not depend on which other recordings are
present. :func:`split_with_fallback` never leaves a needed side empty without saying so (a
source of one recording is split by window, in time); :class:`RunSplit` and
:func:`select_split` give evaluation the side a training run gave each recording.

Pure Python (no torch, no Lightning): the data module and evaluation both use it.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "SIDES",
    "SPLIT_STATE",
    "EmptySplitError",
    "RunSplit",
    "Split",
    "assign_split",
    "select_split",
    "split_indices",
    "split_with_fallback",
]


#: The sides of a split, in hash order: validation takes the lowest hashes, test the highest.
SIDES = ("train", "val", "test")


def _check_fractions(val_fraction: float, test_fraction: float) -> None:
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction: expected a number in [0, 1], got {val_fraction}")
    if not 0.0 <= test_fraction <= 1.0:
        raise ValueError(f"test_fraction: expected a number in [0, 1], got {test_fraction}")
    if val_fraction + test_fraction > 1.0:
        raise ValueError(
            f"val_fraction + test_fraction: expected at most 1, got {val_fraction} + "
            f"{test_fraction}"
        )


def assign_split(key: str, val_fraction: float, seed: int = 0, test_fraction: float = 0.0) -> str:
    """``"val"``, ``"test"`` or ``"train"`` for a split key, by a keyed hash.

    The hash ``h`` of ``(seed, key)`` is uniform in [0, 1): ``h < val_fraction`` validates,
    ``h >= 1 - test_fraction`` tests, the rest trains. So the assignment is stable across runs
    and machines, does not depend on which other recordings are present, and a test side only
    ever takes recordings from training: with ``test_fraction=0`` every key gets exactly the
    side it had before test sides existed, and the validation set never depends on
    ``test_fraction``.

    Args:
        key: the recording's split key.
        val_fraction: expected fraction of recordings in validation, in [0, 1].
        seed: changes the assignment.
        test_fraction: expected fraction of recordings held out for testing, in [0, 1];
            ``val_fraction + test_fraction <= 1``.

    Raises:
        ValueError: for fractions outside [0, 1] or summing to more than 1.
    """
    _check_fractions(val_fraction, test_fraction)
    h = _hash_unit(key, seed)
    if h < val_fraction:
        return "val"
    return "test" if h >= 1.0 - test_fraction else "train"


def split_indices(
    keys: Sequence[str], val_fraction: float, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Indices of the train and validation samples, given each sample's split key."""
    sides = _sides_by_hash(keys, val_fraction, 0.0, seed)
    return sides["train"], sides["val"]


def _sides_by_hash(
    keys: Sequence[str],
    val_fraction: float,
    test_fraction: float,
    seed: int,
    moved: Mapping[str, str] | None = None,
) -> dict[str, list[int]]:
    """Side -> sample indices by :func:`assign_split`, ``moved`` overriding whole recordings."""
    memo: dict[str, str] = dict(moved or {})
    out: dict[str, list[int]] = {side: [] for side in SIDES}
    for i, k in enumerate(keys):
        side = memo.get(k)
        if side is None:
            side = memo[k] = assign_split(k, val_fraction, seed, test_fraction)
        out[side].append(i)
    return out


class EmptySplitError(ValueError):
    """A split that training or evaluation needs would be empty; the message says how to fix it."""


@dataclass(frozen=True)
class Split:
    """The train / validation / test indices and how they were made.

    Attributes:
        train: indices of the training samples.
        val: indices of the validation samples.
        by: ``"recording"`` (every window of a recording on one side) or ``"window"`` (the
            fallback for a source of one recording: its last windows in time validate).
        note: what the fallback did, for the user (None when the hash split was used as is).
        test: indices of the held-out test samples (empty with ``test_fraction=0``).
        moved: recording key -> the side the fallback moved it to (empty when the hash split
            was used as is); with the fractions and the seed this reproduces the split exactly
            on any set of recordings (:func:`split_with_fallback` ``moved=``).
    """

    train: list[int]
    val: list[int]
    by: str = "recording"
    note: str | None = None
    test: list[int] = field(default_factory=list)
    moved: dict[str, str] = field(default_factory=dict)

    def side(self, name: str) -> list[int]:
        """The indices of ``"train"``, ``"val"`` or ``"test"``.

        Raises:
            ValueError: for another name.
        """
        if name not in SIDES:
            raise ValueError(f"split: expected one of {', '.join(SIDES)}, got {name!r}")
        return {"train": self.train, "val": self.val, "test": self.test}[name]


def split_with_fallback(
    keys: Sequence[str],
    val_fraction: float,
    seed: int = 0,
    *,
    order: Sequence[float] | None = None,
    test_fraction: float = 0.0,
    moved: Mapping[str, str] | None = None,
) -> Split:
    """:func:`assign_split` per recording, never leaving a side empty without saying so.

    When the recording hash leaves a needed side empty (validation; test when
    ``test_fraction > 0``; training) but there are enough recordings, the recording nearest
    that side's hash threshold moves over (still no window of one recording on two sides); the
    moves are kept in ``Split.moved`` and said in ``Split.note``. A source of one recording
    (e.g. the 43 nuScenes samples of one scene) without a test side is split by window instead:
    its last ``ceil(val_fraction * n)`` windows by ``order`` (the current time step) validate;
    those windows overlap the training ones in time, which ``note`` says.

    With ``moved`` (the ``Split.moved`` of a training run, for evaluation) the hash assignment
    with those overrides is returned as is, without any fallback: every recording gets the side
    it had in that run whichever other recordings are present, and a side may be empty.

    Args:
        keys: each sample's split key.
        val_fraction: fraction of recordings in validation, in (0, 1]; 1 puts every sample in
            validation (for evaluation; training then has nothing to learn from).
        seed: seed of the hash.
        order: per-sample sort key of the window fallback (default: sample order).
        test_fraction: fraction of recordings held out for testing (never trained or
            validated on), in [0, 1); ``val_fraction + test_fraction <= 1``.
        moved: recording key -> side overrides recorded by a training run (see above).

    Raises:
        EmptySplitError: no samples, ``val_fraction`` 0 (no validation set), fewer than two
            samples (no way to have both sides), or a test side asked of fewer than three
            recordings.
        ValueError: for fractions outside [0, 1] or summing to more than 1.
    """
    _check_fractions(val_fraction, test_fraction)
    if moved is not None:
        sides = _sides_by_hash(keys, val_fraction, test_fraction, seed, moved)
        return Split(sides["train"], sides["val"], test=sides["test"], moved=dict(moved))
    if not keys:
        raise EmptySplitError("data: the source gave no samples (see 'ontrack data inspect')")
    if val_fraction <= 0:
        raise EmptySplitError(
            "data.val_fraction: 0 leaves the validation split empty; the metrics and best.ckpt "
            "need one (e.g. data.val_fraction=0.2)"
        )
    if len(keys) < 2:
        raise EmptySplitError(
            f"data: {len(keys)} sample cannot be split into training and validation"
        )
    recordings = sorted(set(keys), key=lambda k: _hash_unit(k, seed))
    if test_fraction > 0 and len(recordings) < 3:
        raise EmptySplitError(
            f"data.test_fraction: {test_fraction} needs at least 3 recordings (one each for "
            f"training, validation and test); the source has {len(recordings)} "
            f"({', '.join(recordings)}); a held-out test side is never split by window"
        )
    if val_fraction >= 1:  # explicit: everything validates (evaluation only)
        return Split([], list(range(len(keys))))
    sides = _sides_by_hash(keys, val_fraction, test_fraction, seed)
    if sides["train"] and sides["val"] and (sides["test"] or test_fraction == 0):
        return Split(sides["train"], sides["val"], test=sides["test"])
    if len(recordings) >= 2:
        return _move_recordings(keys, recordings, val_fraction, test_fraction, seed)
    sort_key = list(order) if order is not None else list(range(len(keys)))
    ranked = sorted(range(len(keys)), key=lambda i: (sort_key[i], i))
    n_val = min(max(math.ceil(val_fraction * len(keys)), 1), len(keys) - 1)
    val = sorted(ranked[len(keys) - n_val :])
    train = sorted(ranked[: len(keys) - n_val])
    note = (
        f"all {len(keys)} samples come from one recording ({recordings[0]!r}); split by window "
        f"instead: its last {n_val} windows in time validate (they overlap the training "
        "windows in time, so validation is not independent of training)"
    )
    return Split(train, val, "window", note)


def _move_recordings(
    keys: Sequence[str],
    recordings: list[str],
    val_fraction: float,
    test_fraction: float,
    seed: int,
) -> Split:
    """The recording fallback: shift the side boundaries in hash order by as little as needed.

    In hash order the recordings form three consecutive blocks: validation (lowest), training,
    test (highest). An empty needed block takes the neighbouring recording nearest its
    threshold; training, when emptied, takes back the edge recording of the larger other block.
    """
    n = len(recordings)
    before = {k: assign_split(k, val_fraction, seed, test_fraction) for k in recordings}
    n_val = sum(side == "val" for side in before.values())
    n_test = sum(side == "test" for side in before.values())
    n_val = max(n_val, 1)
    if test_fraction > 0:
        n_test = max(n_test, 1)
    while n - n_val - n_test < 1:
        if n_val >= n_test:
            n_val -= 1
        else:
            n_test -= 1
    after = {
        k: "val" if i < n_val else "test" if i >= n - n_test else "train"
        for i, k in enumerate(recordings)
    }
    moved = {k: after[k] for k in recordings if after[k] != before[k]}
    side_names = {"train": "training", "val": "validation", "test": "test"}
    emptied = [
        side_names[side]
        for side in SIDES
        if not any(v == side for v in before.values()) and (side != "test" or test_fraction > 0)
    ]
    fractions = f"val_fraction={val_fraction}" + (
        f", test_fraction={test_fraction}" if test_fraction > 0 else ""
    )
    what = "; ".join(
        f"recording {k!r} ({sum(key == k for key in keys)} samples) moved to "
        f"{side_names[side] if len(moved) > 1 else 'it'}"
        for k, side in moved.items()
    )
    note = f"the recording split ({fractions}) left the {' and '.join(emptied)} split empty; {what}"
    sides = _sides_by_hash(keys, val_fraction, test_fraction, seed, moved)
    return Split(sides["train"], sides["val"], "recording", note, sides["test"], moved)


#: The key of the split record in
#: :meth:`~ontrack.training.datamodule.SampleDataModule.state_dict` (and so in checkpoints).
SPLIT_STATE = "ontrack_split"


@dataclass(frozen=True)
class RunSplit:
    """How a training run split its recordings, as evaluation needs it to pick one side.

    Attributes:
        val_fraction: the run's ``data.val_fraction``.
        test_fraction: the run's ``data.test_fraction``.
        seed: the run's ``data.split_seed``.
        by: ``"recording"`` or ``"window"`` (None when the run did not record its split).
        moved: the fallback's moves (None when the run did not record its split).
    """

    val_fraction: float
    test_fraction: float = 0.0
    seed: int = 0
    by: str | None = None
    moved: dict[str, str] | None = None

    @classmethod
    def from_checkpoint(cls, checkpoint: Mapping[str, Any]) -> RunSplit:
        """The split of a checkpoint written by ``ontrack train`` (a ``torch.load`` dict).

        The fractions and seed come from the run's saved configuration
        (``hyper_parameters["data"]``), the fallback's moves from the data module's state
        (:data:`SPLIT_STATE`; checkpoints written before it existed have none, and then the
        fallback is recomputed on the evaluated recordings).

        Raises:
            ValueError: when the checkpoint holds no data configuration.
        """
        hparams = checkpoint.get("hyper_parameters") or {}
        data = hparams.get("data") if isinstance(hparams, Mapping) else None
        if not isinstance(data, Mapping):
            raise ValueError("checkpoint: no data configuration in its hyper-parameters")
        state: Mapping[str, Any] | None = None
        for value in checkpoint.values():
            if isinstance(value, Mapping) and isinstance(value.get(SPLIT_STATE), Mapping):
                state = value[SPLIT_STATE]
                break
        # the data module's defaults for keys a configuration omits
        vf = float(data.get("val_fraction", 0.2))
        tf = float(data.get("test_fraction") or 0.0)
        seed = int(data.get("split_seed") or 0)
        if state is None:
            return cls(vf, tf, seed)
        moved = {str(k): str(v) for k, v in dict(state.get("moved") or {}).items()}
        return cls(vf, tf, seed, str(state.get("by", "recording")), moved)

    def describe(self) -> str:
        """``"val_fraction=..., test_fraction=..., split_seed=..."`` for messages."""
        return (
            f"val_fraction={self.val_fraction:g}, test_fraction={self.test_fraction:g}, "
            f"split_seed={self.seed}"
        )


def select_split(
    keys: Sequence[str],
    side: str,
    run: RunSplit,
    *,
    order: Sequence[float] | None = None,
    source: str = "the source",
) -> tuple[list[int], Split, str | None]:
    """The indices of the samples on ``side`` of a training run's split (for evaluation).

    A run that recorded its split (``run.moved`` set) gives every recording exactly the side
    it had in training, whichever recordings ``keys`` holds; a window split (one recording) and
    a run without a record are recomputed with :func:`split_with_fallback` on ``keys``, which
    reproduces training when ``keys`` are the training source's.

    Args:
        keys: each sample's split key.
        side: ``"train"``, ``"val"`` or ``"test"``.
        run: the run's split settings (:meth:`RunSplit.from_checkpoint`).
        order: per-sample time order (the window fallback's).
        source: the source's name, for the error message.

    Returns:
        ``(indices, split, note)``: the chosen samples in source order, the whole split, and a
        note when the split had to be recomputed (else None).

    Raises:
        EmptySplitError: when no sample of ``keys`` is on ``side``, naming the source, the side
            and the run's fractions.
        ValueError: for an unknown side.
    """
    if side not in SIDES:
        raise ValueError(f"split: expected one of {', '.join(SIDES)}, got {side!r}")
    note = None
    if run.moved is not None and run.by != "window":
        split = split_with_fallback(
            keys, run.val_fraction, run.seed, test_fraction=run.test_fraction, moved=run.moved
        )
    else:
        try:
            split = split_with_fallback(
                keys, run.val_fraction, run.seed, order=order, test_fraction=run.test_fraction
            )
        except EmptySplitError as exc:
            raise EmptySplitError(
                f"--split {side}: {source} cannot be split with the run's settings "
                f"({run.describe()}): {exc}"
            ) from exc
        why = "a window split" if run.by == "window" else "the checkpoint has no split record"
        note = (
            f"split recomputed on the evaluated samples ({why}); it equals the training split "
            "when they are the training source's"
        )
    chosen = split.side(side)
    if not chosen:
        hint = (
            " (the run has no test side: train with data.test_fraction > 0)"
            if side == "test" and run.test_fraction == 0
            else ""
        )
        raise EmptySplitError(
            f"--split {side}: none of the {len(keys)} samples of {source} is in the run's "
            f"{side} split ({run.describe()}){hint}"
        )
    return chosen, split, note


def _hash_unit(key: str, seed: int) -> float:
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64
