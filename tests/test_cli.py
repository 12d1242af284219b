"""Command line: the quick start and the benchmark run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ontrack.bench.losses import main as bench_main
from ontrack.cli import main


def test_demo_refinement_reduces_offroad(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--scenes", "6", "--steps", "15", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert results["refined"]["offroad"] < results["initial"]["offroad"]
    assert results["refined"]["direction"] < results["initial"]["direction"]


def test_loss_benchmark_smoke(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    code = bench_main(
        ["--data", str(sample_data), "--sizes", "1", "--repeats", "1", "--out", str(out)]
    )
    assert code == 0
    rows = json.loads(out.read_text())
    losses = {r["loss"] for r in rows}
    assert {"offroad", "direction", "diversity", "all three", "offroad all-pairs"} <= losses
    assert {r["case"] for r in rows} == {"200 m box", "whole map"}
    assert "x faster" in capsys.readouterr().out
