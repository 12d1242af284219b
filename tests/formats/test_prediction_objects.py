"""The format objects: each writes its file and reads it back into the same predictions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ontrack.formats.evaluation.files import ATTACK_COLUMNS
from ontrack.formats.predictions import (
    Av2Submission,
    NuScenesPredictions,
    PredictionFileError,
    ProblemLog,
    prediction_format,
    read_predictions,
)
from tests.prediction_writers import constant_velocity, probabilities, write_av2, write_nuscenes

LIMIT = 5  # samples of the export


@pytest.fixture(scope="module")
def export(nuscenes_export: Path) -> pa.Table:
    return pq.read_table(nuscenes_export).slice(0, LIMIT)


def _submission(export: pa.Table, world: np.ndarray, valid: np.ndarray) -> Av2Submission:
    prob = np.broadcast_to(probabilities(), valid.shape)
    keys = {name: export.column(name).to_pylist() for name in ("scenario_id", "track_id")}
    keys["sample_id"] = export.column("sample_id").to_pylist()
    columns = Av2Submission.columns(world, prob, valid, keys)
    return Av2Submission(pa.table(columns, schema=Av2Submission.schema()))


def test_av2_submission_round_trip(export: pa.Table, tmp_path: Path) -> None:
    world = constant_velocity(export)  # (N, 6, 60, 2)
    valid = np.ones(world.shape[:2], dtype=bool)
    valid[1, 3:] = False  # sample 1 has 3 modes
    path = tmp_path / "p.parquet"
    _submission(export, world, valid).to_file(path)
    read = Av2Submission.from_file(path)
    assert read.table.schema == Av2Submission.schema()
    # The modes of each sample in the order of the file (the model's order) ...
    ids = export.column("sample_id").to_pylist()
    by_sample = read.by_sample()
    assert list(by_sample) == ids
    for i, sid in enumerate(ids):
        np.testing.assert_array_equal(by_sample[sid].trajectories, world[i, valid[i]])
        np.testing.assert_array_equal(by_sample[sid].probabilities, probabilities()[valid[i]])
    assert list(read.by_sample(sample_ids=[ids[2]])) == [ids[2]]
    # ... and validated: one entry per sample_id, in the canonical order (probability first).
    problems = ProblemLog()
    pfile = read.validate(60, problems)
    assert pfile.format == "av2-parquet" and pfile.steps == 60 and pfile.rows == valid.sum()
    assert [e.key for e in pfile.entries] == [("sample_id", s) for s in ids]
    assert problems.counts == {} and problems.normalised == 1  # sample 1: 0.6 of 1
    for i, entry in enumerate(pfile.entries):
        assert (np.diff(entry.probabilities) <= 0).all()
        got = {m.tobytes() for m in entry.trajectories}
        assert got == {m.tobytes() for m in world[i, valid[i]]}


def test_av2_submission_reads_what_outside_writers_write(export: pa.Table, tmp_path: Path) -> None:
    world = constant_velocity(export)
    ours = tmp_path / "ours.parquet"
    _submission(export, world, np.ones(world.shape[:2], dtype=bool)).to_file(ours)
    theirs = write_av2(export, world, tmp_path / "theirs.parquet")
    a, b = (read_predictions(p, 60, ProblemLog()) for p in (ours, theirs))
    assert [e.key for e in a.entries] == [e.key for e in b.entries]
    for x, y in zip(a.entries, b.entries, strict=True):
        np.testing.assert_array_equal(x.trajectories, y.trajectories)
        np.testing.assert_array_equal(x.probabilities, y.probabilities)


def _variant(table: pa.Table, kind: str, power: float) -> pa.Table:
    rows = table.num_rows
    with_attack = table.append_column(ATTACK_COLUMNS[0], pa.array([kind] * rows))
    with_attack = with_attack.append_column(ATTACK_COLUMNS[1], pa.array([power] * rows))
    return with_attack.cast(Av2Submission.schema(attacked=True))


def test_by_sample_of_attacked_predictions(export: pa.Table, tmp_path: Path) -> None:
    world = constant_velocity(export)
    valid = np.ones(world.shape[:2], dtype=bool)
    variants = [
        _variant(_submission(export, world, valid).table, "smooth_turn", 3.0),
        _variant(_submission(export, world + 1.0, valid).table, "ripple_road", 2.0),
    ]
    path = tmp_path / "attacked.parquet"
    Av2Submission(pa.concat_tables(variants)).to_file(path)
    read = Av2Submission.from_file(path)
    got = read.by_sample(attack=("ripple_road", 2.0))
    assert list(got) == export.column("sample_id").to_pylist()
    for i, modes in enumerate(got.values()):
        np.testing.assert_array_equal(modes.trajectories, world[i] + 1.0)
    with pytest.raises(PredictionFileError, match="no predictions for the attack variant x:1"):
        read.by_sample(attack=("x", 1.0))
    keyless = write_av2(export, world, tmp_path / "n.parquet", sample_id=False)
    plain = Av2Submission.from_file(keyless)
    with pytest.raises(PredictionFileError, match=r"n\.parquet: column 'sample_id' is missing"):
        plain.by_sample()
    original = Av2Submission.from_file(write_av2(export, world, tmp_path / "o.parquet"))
    with pytest.raises(PredictionFileError, match=r"o\.parquet: column 'attack_kind' is missing"):
        original.by_sample(attack=("smooth_turn", 3.0))


def test_nuscenes_predictions_round_trip(export: pa.Table, tmp_path: Path) -> None:
    world = constant_velocity(export)
    theirs = write_nuscenes(export, world, tmp_path / "theirs.json")
    read = NuScenesPredictions.from_file(theirs)
    ours = tmp_path / "ours.json"
    NuScenesPredictions(read.items).to_file(ours)
    assert json.loads(ours.read_text()) == json.loads(theirs.read_text())
    pfile = read_predictions(ours, 60, ProblemLog())
    assert pfile.format == "nuscenes-json" and len(pfile.entries) == LIMIT
    for i, (entry, scen) in enumerate(
        zip(pfile.entries, export.column("scenario_id").to_pylist(), strict=True)
    ):
        _, instance, sample = scen.split("_")
        assert entry.key == ("instance_sample", (instance, sample))
        assert {m.tobytes() for m in entry.trajectories} == {m.tobytes() for m in world[i]}
    with pytest.raises(ValueError):
        NuScenesPredictions([{"prediction": [[[float("nan"), 0.0]]]}]).to_file(tmp_path / "x.json")
    assert not (tmp_path / "x.json").exists()


def test_the_suffix_names_the_format(tmp_path: Path) -> None:
    assert prediction_format(Path("a.PQ")) is Av2Submission
    assert prediction_format(Path("a.json")) is NuScenesPredictions
    with pytest.raises(PredictionFileError, match=r"a\.csv: unknown prediction format"):
        prediction_format(Path("a.csv"))
