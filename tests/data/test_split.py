"""The split by recording: the keyed hash, the held-out test side, the fallback, a run's split."""

from __future__ import annotations

import hashlib

import pytest

from ontrack.data.split import (
    SPLIT_STATE,
    EmptySplitError,
    RunSplit,
    assign_split,
    select_split,
    split_indices,
    split_with_fallback,
)


def test_assign_split_is_stable_and_fraction_roughly_right() -> None:
    keys = [f"av2/log{i}" for i in range(4000)]
    _, val = split_indices(keys, 0.2, seed=3)
    assert abs(len(val) / len(keys) - 0.2) < 0.03
    assert assign_split("av2/log7", 0.2, 3) == assign_split("av2/log7", 0.2, 3)
    assert split_indices(keys, 0.0)[1] == [] and split_indices(keys, 1.0)[0] == []
    with pytest.raises(ValueError, match="val_fraction"):
        assign_split("x", 1.5)


# ------------------------------------------------------------------------- held-out test side


def _unit_hash(key: str, seed: int) -> float:
    """The split hash, written out independently of the module (blake2b, 8 bytes)."""
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


def test_no_test_fraction_keeps_every_assignment_of_the_two_way_split() -> None:
    keys = [f"nuscenes/scene-{i:04d}" for i in range(500)] + [f"av2/log{i}" for i in range(500)]
    for seed in (0, 3):
        for vf in (0.1, 0.2, 0.5):
            # the two-way rule as it was before test sides: validation iff hash < fraction
            before = ["val" if _unit_hash(k, seed) < vf else "train" for k in keys]
            assert [assign_split(k, vf, seed) for k in keys] == before
            assert [assign_split(k, vf, seed, test_fraction=0.0) for k in keys] == before
            split = split_with_fallback(keys, vf, seed)
            assert split.test == [] and split.moved == {} and split.note is None
            assert split.val == [i for i, side in enumerate(before) if side == "val"]
            assert split.train == [i for i, side in enumerate(before) if side == "train"]


def test_a_test_side_takes_recordings_from_training_only() -> None:
    keys = [f"av2/log{i}" for i in range(3000)]
    two = split_with_fallback(keys, 0.2, 1)
    three = split_with_fallback(keys, 0.2, 1, test_fraction=0.25)
    assert three.val == two.val  # validation does not depend on the test fraction
    assert set(three.train) | set(three.test) == set(two.train)
    assert three.test == [i for i, k in enumerate(keys) if _unit_hash(k, 1) >= 0.75]
    assert abs(len(three.test) / len(keys) - 0.25) < 0.03
    with pytest.raises(ValueError, match="val_fraction \\+ test_fraction"):
        assign_split("x", 0.6, 0, test_fraction=0.5)


def test_fallback_fills_an_empty_test_side_and_its_moves_reproduce_it() -> None:
    keys = [f"scene-{i}" for i in range(4) for _ in range(3)]
    assert {assign_split(k, 0.01, 0, 0.01) for k in keys} == {"train"}
    split = split_with_fallback(keys, 0.01, test_fraction=0.01)
    sides = {s: {keys[i] for i in split.side(s)} for s in ("train", "val", "test")}
    assert [len(sides[s]) for s in ("train", "val", "test")] == [2, 1, 1]
    assert not (sides["train"] & sides["val"] or sides["train"] & sides["test"])
    assert split.note is not None and "validation and test split empty" in split.note
    # in hash order: the lowest recording validates, the highest tests
    ranked = sorted(set(keys), key=lambda k: _unit_hash(k, 0))
    assert sides["val"] == {ranked[0]} and sides["test"] == {ranked[-1]}
    assert split.moved == {ranked[0]: "val", ranked[-1]: "test"}
    # evaluation on only the test recording's samples: the recorded moves put it on test
    only = [k for k in keys if k == ranked[-1]]
    again = split_with_fallback(only, 0.01, test_fraction=0.01, moved=split.moved)
    assert again.test == list(range(len(only))) and not again.train and not again.val


def test_a_test_side_needs_three_recordings() -> None:
    keys = ["a", "a", "b", "b"]
    with pytest.raises(EmptySplitError, match=r"test_fraction: 0\.2 needs at least 3 recordings"):
        split_with_fallback(keys, 0.3, test_fraction=0.2)


def test_select_split_names_the_source_and_fractions_when_empty() -> None:
    run = RunSplit(0.3, 0.0, 2, "recording", {})
    with pytest.raises(EmptySplitError) as err:
        select_split(["a", "b"], "test", run, source="data/x")
    message = str(err.value)
    assert "data/x" in message and "val_fraction=0.3, test_fraction=0, split_seed=2" in message
    assert "data.test_fraction > 0" in message
    ckpt = {
        "hyper_parameters": {"data": {"val_fraction": 0.25, "test_fraction": 0.25}},
        "TrainingDataModule": {SPLIT_STATE: {"by": "recording", "moved": {"a": "test"}}},
    }
    got = RunSplit.from_checkpoint(ckpt)
    assert got == RunSplit(0.25, 0.25, 0, "recording", {"a": "test"})
    chosen, _, note = select_split(["a", "b", "a"], "test", got)
    assert chosen == [0, 2] and note is None
