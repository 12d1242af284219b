"""``ontrack evaluate`` on the command line: table, JSON, and errors with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ontrack.cli import main
from tests.evaluation.conftest import constant_velocity, write_av2


def test_evaluate_predictions_prints_table_and_json(
    sample_data: Path, nuscenes_export: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    export = pq.read_table(nuscenes_export).slice(0, 3)
    path = write_av2(export, constant_velocity(export), tmp_path / "p.parquet")
    data = str(sample_data / "nuscenes-prediction-samples")
    args = ["evaluate", "--predictions", str(path), "--data", data, "--limit", "3"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "3 of 3 samples scored" in out and "min_ade" in out and "95% interval" in out
    assert main([*args, "--out", str(tmp_path / "b"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["predictions_matched"] == 3
    assert summary == json.loads((tmp_path / "b" / "summary.json").read_text())
    # the same directory again: refused, nothing overwritten
    assert main([*args, "--out", str(tmp_path / "b")]) == 2
    assert "already exists" in capsys.readouterr().err


def test_evaluate_needs_exactly_one_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["evaluate", "--data", "synthetic:2:0", "--out", str(tmp_path / "x")]) == 2
    assert "give either a checkpoint" in capsys.readouterr().err
    missing = tmp_path / "missing.parquet"
    code = main(
        ["evaluate", "--predictions", str(missing), "--data", "synthetic:2:0", "--out",
         str(tmp_path / "y")]
    )  # fmt: skip
    assert code == 2
    assert f"{missing}: prediction file not found" in capsys.readouterr().err
