"""`data prepare` and `data inspect` as the command line runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ontrack.cli import main


def test_inspect_json_and_plot(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    png = tmp_path / "sample.png"
    src = sample_data / "argoverse2" / "forecasting_scenarios"
    code = main(["data", "inspect", str(src), "--json", "--plot", str(png)])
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
    assert main([*args, "--units-per-shard", "2"]) == 0
    prep = json.loads(capsys.readouterr().out)
    assert prep["complete"] and prep["windows"] == 6 and prep["shards_written"] == 3
    assert main(["data", "inspect", prep["path"], "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["windows"] == 6 and report["future_on_drivable_fraction"] == 1.0
    assert main(["data", "inspect", "synthetic:6:2", "--json"]) == 0
    direct = json.loads(capsys.readouterr().out)
    assert direct["windows"] == 6 and direct["skipped"] == report["skipped"]


def test_errors_name_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope"
    assert main(["data", "inspect", str(missing), "--json"]) == 2
    assert "nope" in capsys.readouterr().err
    bad = ["data", "prepare", "synthetic:2", "--out", str(tmp_path), "--num-shards", "0"]
    assert main(bad) == 2
    assert "num_shards" in capsys.readouterr().err


def _source_with_bad_files(sample_data: Path, tmp_path: Path) -> tuple[Path, Path, Path]:
    """Two real nuScenes samples, a truncated copy of one and a text file named ``.pkl``."""
    src = tmp_path / "src"
    src.mkdir()
    real = sorted((sample_data / "nuscenes-prediction-samples" / "nuscenes_0").glob("sd_*.pkl"))
    for f in real[:2]:
        (src / f.name).write_bytes(f.read_bytes())
    truncated = src / "truncated.pkl"
    truncated.write_bytes(real[0].read_bytes()[:2000])
    text = src / "notes.pkl"
    text.write_text("not a pickle\n")
    return src, truncated, text


def test_inspect_names_each_unreadable_file(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src, truncated, text = _source_with_bad_files(sample_data, tmp_path)
    assert main(["data", "inspect", str(src)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "2 windows from 2 scenes"
    named = [line for line in lines if line.startswith("  skipped file ")]
    assert len(named) == 2
    assert any(str(truncated) in line and "truncated" in line for line in named)
    assert any(str(text) in line and "expected a readable pickle" in line for line in named)
    assert main(["data", "inspect", str(src), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert sorted(path for path, _ in report["skipped_files"]) == sorted(
        [str(text), str(truncated)]
    )

    assert main(["data", "inspect", str(src), "--strict"]) == 1
    captured = capsys.readouterr()
    (err,) = captured.err.strip().splitlines()
    assert err.startswith("ontrack data inspect: error (--strict): ")
    assert str(text) in err or str(truncated) in err


def test_zero_windows_is_an_error(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, truncated, _ = _source_with_bad_files(sample_data, tmp_path)
    assert main(["data", "inspect", str(truncated)]) == 2
    captured = capsys.readouterr()
    (err,) = captured.err.strip().splitlines()
    assert err.startswith(f"ontrack data inspect: error: {truncated}: no samples")
    assert "read: DataFormatError 1" in err  # says why: the one file could not be read


def test_out_of_range_sample_is_an_error(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = sample_data / "nuscenes-prediction-samples"
    png = tmp_path / "x.png"
    assert main(["data", "inspect", str(src), "--plot", str(png), "--sample", "99"]) == 2
    err = capsys.readouterr().err
    assert "--sample 99 is out of range: 43 samples (0..42)" in err and not png.exists()
    assert main(["data", "inspect", str(src), "--plot", str(png), "--sample", "-1"]) == 2
    assert main(["data", "inspect", str(src), "--plot", str(png), "--sample", "42"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_prepare_names_unreadable_files_and_strict_fails(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src, truncated, text = _source_with_bad_files(sample_data, tmp_path)
    out = tmp_path / "cache"
    assert main(["data", "prepare", str(src), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"skipped file {truncated}" in printed and f"skipped file {text}" in printed
    assert main(["data", "prepare", str(src), "--out", str(out), "--strict"]) == 1
    err = capsys.readouterr().err
    assert "error (--strict)" in err and "2 unreadable files in all" in err
