"""Runs never destroy results: the same command twice keeps both runs; finished runs are
never re-entered; an empty split is an error before training or a printed fallback."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from ontrack.cli import main
from ontrack.data.split import EmptySplitError, assign_split, split_with_fallback

from .conftest import TINY

STEPS = ["trainer.max_steps=2", "trainer.checkpoint_every_n_steps=1"]


def _snapshot(run_dir: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(run_dir)): p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file()
    }


def _csv_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "logs" / "metrics.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def test_same_command_twice_keeps_both_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["train", *TINY, *STEPS]) == 0
    (first,) = (tmp_path / "runs").iterdir()
    before = _snapshot(first)
    assert {"config.yaml", "metrics.json", "checkpoints/last.ckpt", "logs/metrics.csv"} <= set(
        before
    )
    assert len(_csv_rows(first)) >= 2  # a training curve, not one row
    capsys.readouterr()

    assert main(["train", *TINY, *STEPS]) == 0
    out = capsys.readouterr().err
    second = first.with_name(first.name + "-2")
    assert f"finished run: runs/{first.name} (step 2;" in out and "not re-entered" in out
    assert f"this run: runs/{second.name}" in out
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [first.name, second.name]
    assert _snapshot(first) == before  # byte for byte: nothing rewritten, nothing deleted
    result = json.loads((second / "metrics.json").read_text())
    assert result["global_step"] == 2 and result["resumed_from"] is None
    assert len(_csv_rows(second)) >= 2


def test_a_finished_run_dir_is_never_re_entered(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    assert main(["train", *TINY, *STEPS, f"run_dir={run_dir}"]) == 0
    before = _snapshot(run_dir)
    min_ade = json.loads((run_dir / "metrics.json").read_text())["metrics"]["min_ade"]
    capsys.readouterr()
    for extra in ([], ["resume=true"], ["resume=false"]):
        assert main(["train", *TINY, *STEPS, f"run_dir={run_dir}", *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert err.startswith("ontrack train: configuration error: ")
        assert f"{run_dir} (step 2; min_ade {min_ade:.4f}" in err
        if extra == ["resume=true"]:
            assert "resume=true continues only an unfinished run" in err
        else:
            assert "is a finished run and is never re-entered" in err
    assert _snapshot(run_dir) == before


def test_resume_true_without_an_unfinished_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "nothing"
    assert main(["train", *TINY, *STEPS, f"run_dir={run_dir}", "resume=true"]) == 2
    err = capsys.readouterr().err
    assert "resume: resume=true but" in err and "last.ckpt does not exist" in err
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["train", *TINY, *STEPS, f"run_dir={other}"]) == 2
    assert "holds files that are not a run" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"


def test_a_source_of_one_recording_splits_by_window_and_says_so(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The README's data=nuscenes_samples: 43 samples of one scene (the scene split left
    validation empty before); now a printed window-level fallback with real metrics."""
    run_dir = tmp_path / "nu"
    overrides = [
        "model=autobots_tiny",
        "data=nuscenes_samples",
        f"data.source={sample_data / 'nuscenes-prediction-samples'}",
        "data.batch_size=16",
        "trainer.max_steps=3",  # one epoch of the 34 training samples: validation runs
        "trainer.enable_progress_bar=false",
        f"run_dir={run_dir}",
    ]
    assert main(["train", *overrides]) == 0
    out = capsys.readouterr().out
    n_val = math.ceil(0.2 * 43)
    assert "note: all 43 samples come from one recording ('nuscenes/scene-0103')" in out
    assert f"its last {n_val} windows in time validate" in out
    assert f"metrics of: val split ({n_val} samples, by window), final weights (" in out
    assert f"best.ckpt by val/min_ade: {run_dir / 'checkpoints' / 'best.ckpt'}" in out
    result = json.loads((run_dir / "metrics.json").read_text())
    assert result["evaluated_on"]["split_by"] == "window"
    assert result["evaluated_on"]["samples"] == n_val
    assert result["evaluated_on"]["train_samples"] == 43 - n_val
    assert result["metrics"] and all(math.isfinite(v) for v in result["metrics"].values())
    assert result["best_checkpoint"].endswith("best.ckpt")


def test_no_validation_split_is_an_error_before_training(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    assert main(["train", *TINY, *STEPS, "data.val_fraction=0", f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err
    assert "configuration error: data.val_fraction: 0 leaves the validation split empty" in err
    assert not (run_dir / "checkpoints").exists()
    other = tmp_path / "other"
    assert main(["train", *TINY, *STEPS, "data.val_fraction=1", f"run_dir={other}"]) == 2
    err = capsys.readouterr().err
    assert "configuration error: data.val_fraction: 1 leaves no training samples" in err
    assert not (other / "checkpoints").exists()


def test_recording_fallback_keeps_recordings_whole() -> None:
    keys = [f"scene-{i}" for i in range(3) for _ in range(4)]
    hashed = {k: assign_split(k, 0.01) for k in set(keys)}
    assert set(hashed.values()) == {"train"}  # the plain hash leaves validation empty
    split = split_with_fallback(keys, 0.01)
    assert split.by == "recording" and split.note is not None and "moved to it" in split.note
    val_keys = {keys[i] for i in split.val}
    assert len(val_keys) == 1 and not val_keys & {keys[i] for i in split.train}
    assert len(split.val) == 4 and len(split.train) == 8
    with pytest.raises(EmptySplitError, match="no samples"):
        split_with_fallback([], 0.2)


def test_train_prints_no_third_party_noise(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], recwarn: pytest.WarningsRecorder
) -> None:
    assert main(["train", *TINY, *STEPS, f"run_dir={tmp_path / 'run'}"]) == 0
    captured = capsys.readouterr()
    printed = captured.out + captured.err
    for noise in ("GPU available", "TPU available", "Tip:", "litlogger", "weights_only"):
        assert noise not in printed, noise
    assert "limit_val_batches" not in printed
    assert not [w for w in recwarn if "LeafSpec" in str(w.message)]
    assert "metrics of: val split (" in captured.out  # the run's own output is all there


def test_training_outside_the_cli_is_as_quiet(tmp_path: Path, lightning_notices: list[str]) -> None:
    """A sweep's pool worker calls train() in a fresh process: no banners there either."""
    from ontrack.training.notices import KNOWN_NOTICES
    from ontrack.training.run import prepare_run, train

    settings, cfg = prepare_run([*TINY, *STEPS, f"run_dir={tmp_path / 'run'}"])
    train(settings, cfg, print_summary=False)
    assert lightning_notices  # Lightning's other notices still show ("`Trainer.fit` stopped")
    assert not [n for n in lightning_notices if n.startswith(KNOWN_NOTICES)], lightning_notices
