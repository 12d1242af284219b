"""summary.json through its typed record: what evaluate writes reads back to the same bytes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from ontrack.attack import parse_variants
from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint
from ontrack.formats.evaluation.files import SUMMARY_FILE, variant_label
from ontrack.formats.evaluation.reading import load_evaluation
from ontrack.formats.evaluation.summary import EvaluationFormatError, Summary


@pytest.fixture(scope="module")
def attacked_val(checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A checkpoint evaluation with every optional part: one split side and attack variants."""
    out = tmp_path_factory.mktemp("summary") / "attacked-val"
    options = EvaluationOptions(batch_size=4, split="val", attack=parse_variants("ripple_road:-1"))
    evaluate_checkpoint(checkpoint, "synthetic:10:0", out, options)
    return out / SUMMARY_FILE


def test_written_summary_reads_back_to_the_same_bytes(attacked_val: Path, tmp_path: Path) -> None:
    summary = Summary.read(attacked_val)
    assert summary.settings.split.side == "val" and summary.settings.split.detail is not None
    assert summary.attack is not None and summary.attack.variants == ("ripple_road:-1",)
    assert summary.settings.num_nodes == 1 and summary.timing.predict_seconds is not None
    summary.write(tmp_path / SUMMARY_FILE)
    assert (tmp_path / SUMMARY_FILE).read_bytes() == attacked_val.read_bytes()
    assert Summary.read(tmp_path / SUMMARY_FILE) == summary


def test_undefined_metric_is_nan_and_written_as_null(attacked_val: Path, tmp_path: Path) -> None:
    raw = json.loads(attacked_val.read_text())
    raw["metrics"]["min_ade"].update(estimate=None, low=None, high=None, count=0)
    (tmp_path / SUMMARY_FILE).write_text(json.dumps(raw, indent=1, sort_keys=True) + "\n")
    summary = Summary.read(tmp_path / SUMMARY_FILE)
    assert math.isnan(summary.metrics["min_ade"].estimate)
    summary.write(tmp_path / "again.json")
    assert json.loads((tmp_path / "again.json").read_text())["metrics"]["min_ade"]["low"] is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: s["counts"].pop("rows"), r"field 'counts.rows' is missing"),
        (
            lambda s: s["settings"].update(batch_size="64"),
            r"field 'settings.batch_size': expected an integer, got '64'",
        ),
        (
            lambda s: s["attack"]["worst_case"]["sor"]["all"].update(count=1.5),
            r"field 'attack.worst_case.sor.all.count': expected an integer",
        ),
        (
            lambda s: s["settings"]["split"].pop("split_seed"),
            r"field 'settings.split.split_seed' is missing",
        ),
        (lambda s: s.update(metrics=[]), r"field 'metrics': expected an object, got \[\]"),
    ],
)
def test_bad_summary_names_file_and_key(
    attacked_val: Path, tmp_path: Path, change: object, message: str
) -> None:
    raw = json.loads(attacked_val.read_text())
    change(raw)  # type: ignore[operator]
    bad = tmp_path / "e" / SUMMARY_FILE
    bad.parent.mkdir()
    bad.write_text(json.dumps(raw))
    with pytest.raises(EvaluationFormatError, match=f"e/summary.json: {message}"):
        Summary.read(bad)


def test_evaluation_directory_reads_its_summary_once(attacked_val: Path) -> None:
    evaluation = load_evaluation(attacked_val.parent)
    assert evaluation.summary == Summary.read(attacked_val)
    assert evaluation.settings.attack == ("ripple_road:-1",)


def test_variant_label() -> None:
    assert variant_label("smooth_turn", 2.0) == "smooth_turn:2"
    assert variant_label("ripple_road", -0.5) == "ripple_road:-0.5"
    assert variant_label("smooth_turn", 2, signed=True) == "smooth_turn:+2"
