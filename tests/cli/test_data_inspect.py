"""`ontrack data inspect` on real data: --strict fails on any skipped file, and a source of
nuScenes scenes without their maps says which option is missing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ontrack.cli import main


def _source_with_unrecognised_file(sample_data: Path, tmp_path: Path) -> tuple[Path, Path, int]:
    """Three real nuScenes samples next to a text file no reader recognises."""
    src = tmp_path / "src"
    src.mkdir()
    real = sorted((sample_data / "nuscenes-prediction-samples" / "nuscenes_0").glob("sd_*.pkl"))
    for f in real[:3]:
        (src / f.name).write_bytes(f.read_bytes())
    notes = src / "notes.txt"
    notes.write_text("how these samples were chosen\n")
    return src, notes, 3


def test_strict_fails_on_an_unrecognised_file(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src, notes, files = _source_with_unrecognised_file(sample_data, tmp_path)
    assert main(["data", "inspect", str(src), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["windows"] == files  # one target per prediction sample
    assert [path for path, _ in report["skipped_files"]] == [str(notes)]

    for extra in ([], ["--json"]):
        assert main(["data", "inspect", str(src), "--strict", *extra]) == 1
        captured = capsys.readouterr()
        (err,) = captured.err.strip().splitlines()
        assert err.startswith("ontrack data inspect: error (--strict): ")
        assert str(notes) in err and "unrecognised file" in err
        assert captured.out == ""  # no report: the read failed

    notes.unlink()
    assert main(["data", "inspect", str(src), "--strict"]) == 0


def test_nuscenes_scenes_without_maps_name_the_option(
    sample_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scene = sample_data / "nuscenes-mini-scenes" / "nuscenes_2"  # one whole scene, global frame
    assert main(["data", "inspect", str(scene)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith(f"ontrack data inspect: error: {scene}: no samples")
    assert len(err) == 2 and err[1].startswith("hint: ") and "--nuscenes-map-root" in err[1]

    maps = sample_data / "nuscenes-drivable-area"
    args = ["data", "inspect", str(scene), "--nuscenes-map-root", str(maps), "--json"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["windows"] > 0 and "hint" not in captured.err


def test_no_hint_for_other_sources_without_samples(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    real = sorted((sample_data / "nuscenes-prediction-samples" / "nuscenes_0").glob("sd_*.pkl"))
    truncated = tmp_path / "truncated.pkl"
    truncated.write_bytes(real[0].read_bytes()[:2000])
    assert main(["data", "inspect", str(truncated)]) == 2
    (err,) = capsys.readouterr().err.strip().splitlines()
    assert "no samples" in err
