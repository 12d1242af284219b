"""`data prepare` and `data inspect` as the command line runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ontrack.data.commands import main_for_tests


def test_inspect_json_and_plot(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    png = tmp_path / "sample.png"
    src = sample_data / "argoverse2" / "forecasting_scenarios"
    code = main_for_tests(["data", "inspect", str(src), "--json", "--plot", str(png)])
    assert code == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1  # ONE JSON object
    report = json.loads(out[0])
    assert report["windows"] == 2 and isinstance(report["skipped"], dict)
    assert report["future_on_drivable_fraction"] >= 0.99
    (name,) = report["sources"]
    assert name.startswith("av2:") and report["sources"][name]["windows"] == 2
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_prepare_then_inspect_the_cache(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["data", "prepare", "synthetic:6:2", "--out", str(tmp_path), "--json"]
    assert main_for_tests([*args, "--units-per-shard", "2"]) == 0
    prep = json.loads(capsys.readouterr().out)
    assert prep["complete"] and prep["windows"] == 6 and prep["shards_written"] == 3
    assert main_for_tests(["data", "inspect", prep["path"], "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["windows"] == 6 and report["future_on_drivable_fraction"] == 1.0
    assert main_for_tests(["data", "inspect", "synthetic:6:2", "--json"]) == 0
    direct = json.loads(capsys.readouterr().out)
    assert direct["windows"] == 6 and direct["skipped"] == report["skipped"]


def test_errors_name_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope"
    assert main_for_tests(["data", "inspect", str(missing), "--json"]) == 2
    assert "nope" in capsys.readouterr().err
    bad = ["data", "prepare", "synthetic:2", "--out", str(tmp_path), "--num-shards", "0"]
    assert main_for_tests(bad) == 2
    assert "num_shards" in capsys.readouterr().err
