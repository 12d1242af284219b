"""Bad prediction files: every case is counted with its reason, or an error with --strict,
and the messages name the file, the row or key, and the field."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ontrack.evaluate import EvaluationOptions, evaluate_predictions
from ontrack.formats.predictions import (
    PredictionEntry,
    PredictionFile,
    PredictionFileError,
    ProblemLog,
    match_predictions,
)
from ontrack.io import OutputExistsError
from tests.prediction_writers import constant_velocity, write_av2, write_nuscenes

LIMIT = 4  # samples scored per case (the first ones of the source)


@pytest.fixture(scope="module")
def setup(
    sample_data: Path, nuscenes_export: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, pa.Table, pa.Table, np.ndarray]:
    export = pq.read_table(nuscenes_export).slice(0, LIMIT)
    pred = constant_velocity(export)
    path = write_av2(export, pred, tmp_path_factory.mktemp("good") / "good.parquet")
    return str(sample_data / "nuscenes-prediction-samples"), export, pq.read_table(path), pred


def _set(table: pa.Table, name: str, row: int, value: object) -> pa.Table:
    values = table.column(name).to_pylist()
    values[row] = value
    i = table.column_names.index(name)
    return table.set_column(i, name, pa.array(values, type=table.schema.field(name).type))


def _evaluate(table: pa.Table, data: str, tmp_path: Path, **kwargs: object) -> dict:
    path = tmp_path / f"p{len(list(tmp_path.iterdir()))}.parquet"
    pq.write_table(table, path)
    out = tmp_path / f"eval-{path.stem}"
    options = EvaluationOptions(limit=LIMIT, **kwargs)  # type: ignore[arg-type]
    return evaluate_predictions(path, data, out, options).to_dict()


ROW = 7  # mode 1 of sample 1


def _short(t: pa.Table) -> pa.Table:
    return _set(
        t, "predicted_trajectory_x", ROW, t.column("predicted_trajectory_x")[ROW].as_py()[:59]
    )


def _nan(t: pa.Table) -> pa.Table:
    xs = t.column("predicted_trajectory_y")[ROW].as_py()
    xs[30] = float("nan")
    return _set(t, "predicted_trajectory_y", ROW, xs)


def _inf_prob(t: pa.Table) -> pa.Table:
    return _set(t, "probability", ROW, float("inf"))


def _negative(t: pa.Table) -> pa.Table:
    return _set(t, "probability", ROW, -0.1)


def _duplicate(t: pa.Table) -> pa.Table:
    return pa.concat_tables([t, t.slice(6, 1)])  # an exact copy of row 6: not a 7th mode


def _unknown(t: pa.Table) -> pa.Table:
    extra = t.slice(0, 6)
    return pa.concat_tables([t, _set_all(extra, "sample_id", "scene-0000_x_y/x@10")])


def _set_all(t: pa.Table, name: str, value: str) -> pa.Table:
    i = t.column_names.index(name)
    return t.set_column(i, name, pa.array([value] * t.num_rows, type=pa.string()))


CASES: list[tuple[str, Callable[[pa.Table], pa.Table], str, str, list[str]]] = [
    ("length", _short, "malformed", "wrong trajectory length",
     ["row 7", "predicted_trajectory_x", "expected 60 points", "got 59"]),
    ("nan", _nan, "malformed", "non-finite trajectory",
     ["rows 6-11", "predicted_trajectory_x/y", "NaN or inf"]),
    ("inf", _inf_prob, "malformed", "non-finite probability",
     ["rows 6-11", "probability", "NaN or inf"]),
    ("negative", _negative, "malformed", "negative probability",
     ["rows 6-11", "probability", "negative value -0.1"]),
    ("duplicate", _duplicate, "malformed", "duplicate row",
     ["row 24", "duplicate of row 6", "same trajectory and probability"]),
    ("unknown", _unknown, "predictions_without_sample", "sample_id not in the data",
     ["rows 24-29", "'scene-0000_x_y/x@10'", "no sample of the data has this key"]),
]  # fmt: skip


@pytest.mark.parametrize(("case", "mutate", "category", "reason", "fragments"), CASES)
def test_bad_rows_are_counted_or_raise_with_strict(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray],
    tmp_path: Path,
    case: str,
    mutate: Callable[[pa.Table], pa.Table],
    category: str,
    reason: str,
    fragments: list[str],
) -> None:
    data, export, good, _ = setup
    bad = mutate(good)
    summary = _evaluate(bad, data, tmp_path)
    counts = summary["counts"]
    assert counts[category] == {reason: 1}
    key = repr(export.column("sample_id")[1].as_py())
    message = next(m for m in summary["problems"] if reason.split()[0] in m or "key" in m)
    if case not in ("unknown", "duplicate"):
        # the bad key is left out: its sample has no prediction, the others are scored
        assert counts["predictions_matched"] == LIMIT - 1
        assert counts["samples_without_prediction"] == {"no prediction in the file": 1}
        assert key in message
    else:
        assert counts["predictions_matched"] == LIMIT
    with pytest.raises(PredictionFileError) as err:
        _evaluate(bad, data, tmp_path, strict=True)
    text = str(err.value)
    assert text.startswith(str(tmp_path)) and text.endswith("(--strict)")
    for fragment in fragments:
        assert fragment in text, (fragment, text)


def test_missing_column_is_an_error_naming_it(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, _, good, _ = setup
    with pytest.raises(
        PredictionFileError, match=r"p0\.parquet: missing columns \['probability'\]"
    ):
        _evaluate(good.drop_columns(["probability"]), data, tmp_path)


def test_probabilities_not_summing_to_one_are_normalised_and_counted(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, _, good, _ = setup
    reference = _evaluate(good, data, tmp_path)
    doubled = good.set_column(
        2, "probability", pa.array(np.asarray(good.column("probability")) * 2.0)
    )
    summary = _evaluate(doubled, data, tmp_path)
    assert summary["counts"]["normalised_probabilities"] == LIMIT
    for name, value in reference["metrics"].items():
        assert summary["metrics"][name]["estimate"] == pytest.approx(
            value["estimate"], abs=1e-12, nan_ok=True
        )
    with pytest.raises(PredictionFileError, match=r"probability: probabilities sum to 2, not 1"):
        _evaluate(doubled, data, tmp_path, strict=True)


def test_mode_count_differing_across_samples_is_allowed_and_reported(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, _, good, _ = setup
    keep = np.ones(good.num_rows, dtype=bool)
    keep[11] = False  # sample 1 keeps 5 modes
    fewer = good.filter(pa.array(keep))
    prob = fewer.column("probability").to_numpy().copy()
    prob[6:11] /= prob[6:11].sum()
    fewer = fewer.set_column(2, "probability", pa.array(prob))
    summary = _evaluate(fewer, data, tmp_path, strict=True)
    assert summary["counts"]["mode_counts"] == {"5": 1, "6": LIMIT - 1}
    per_sample = pq.read_table(Path(tmp_path) / "eval-p0" / "per_sample.parquet")
    assert per_sample.column("num_modes").to_pylist() == [6, 5, 6, 6]
    assert [len(v) for v in per_sample.column("offroad_per_mode").to_pylist()] == [6, 5, 6, 6]


def test_samples_without_prediction_are_counted(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, _, good, _ = setup
    summary = _evaluate(good.slice(6), data, tmp_path)
    assert summary["counts"]["samples_without_prediction"] == {"no prediction in the file": 1}
    with pytest.raises(PredictionFileError, match=r"sample '.*': no prediction \(--strict\)"):
        _evaluate(good.slice(6), data, tmp_path, strict=True)


def test_scenario_and_track_key_without_sample_id(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, _, good, _ = setup
    summary = _evaluate(good.drop_columns(["sample_id"]), data, tmp_path, strict=True)
    assert summary["counts"]["predictions_matched"] == LIMIT


def test_windows_of_a_log_need_a_sample_id() -> None:
    entry = PredictionEntry(
        ("scenario_track", ("log", "7")), "('log', '7')", "rows 0-5", np.zeros((6, 60, 2)),
        np.full(6, 1 / 6),
    )  # fmt: skip
    windows = [("log", "7", "log/7@20"), ("log", "7", "log/7@30")]
    pfile = PredictionFile(Path("p.parquet"), "av2-parquet", [entry], 6, 1, 60)
    problems = ProblemLog()
    assert match_predictions(pfile, windows, problems) == {}
    assert problems.count("predictions_without_sample") == {"ambiguous key": 1}
    assert problems.count("samples_without_prediction") == {"no prediction in the file": 2}
    with pytest.raises(PredictionFileError, match=r"rows 0-5 .* 2 samples .* add a 'sample_id'"):
        match_predictions(pfile, windows, ProblemLog(strict=True))


def test_nuscenes_json_problems_name_entry_and_field(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, export, _, pred = setup
    path = write_nuscenes(export, pred, tmp_path / "p.json")
    entries = json.loads(path.read_text())
    del entries[2]["probabilities"]
    path.write_text(json.dumps(entries))
    with pytest.raises(
        PredictionFileError, match=r"p\.json: entry 2: missing fields \['probabilities'\]"
    ):
        evaluate_predictions(path, data, tmp_path / "e1", EvaluationOptions(limit=LIMIT))
    entries = json.loads(write_nuscenes(export, pred, path).read_text())
    entries[1]["probabilities"] = entries[1]["probabilities"][:5]
    entries.append(entries[0])
    path.write_text(json.dumps(entries))
    summary = evaluate_predictions(path, data, tmp_path / "e2", EvaluationOptions(limit=LIMIT))
    summary = summary.to_dict()
    assert summary["counts"]["malformed"] == {"duplicate entry": 1, "wrong probabilities shape": 1}
    assert any(
        "entry 1 (key (" in m and "probabilities: expected 6 values" in m
        for m in summary["problems"]
    )
    with pytest.raises(PredictionFileError, match=r"entry 1 .*probabilities: expected 6 values"):
        evaluate_predictions(
            path, data, tmp_path / "e3", EvaluationOptions(limit=LIMIT, strict=True)
        )


def test_results_are_never_overwritten(
    setup: tuple[str, pa.Table, pa.Table, np.ndarray], tmp_path: Path
) -> None:
    data, _, good, _ = setup
    _evaluate(good, data, tmp_path)
    before = (tmp_path / "eval-p0" / "summary.json").read_bytes()
    path = tmp_path / "p0.parquet"
    with pytest.raises(OutputExistsError, match="already exists and is not empty"):
        evaluate_predictions(path, data, tmp_path / "eval-p0", EvaluationOptions(limit=LIMIT))
    assert (tmp_path / "eval-p0" / "summary.json").read_bytes() == before
