"""Interrupts and resumes: Ctrl-C saves and says how to resume; a resumed log has each step
once; another model on the same run directory is refused before anything is written; the epoch
display and ``--show`` tell the truth; two runs started together never share a directory."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import yaml
from lightning.pytorch.callbacks import Callback

from ontrack.cli import main
from ontrack.io import LOCK_FILE, OutputLock
from ontrack.training.run import prepare_run, train

from .conftest import TINY

#: 12 training samples in batches of 4: 3 steps per epoch, validation every epoch.
SMALL = [*TINY, "data.batch_size=4"]


def _log(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "logs" / "metrics.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _train_steps(run_dir: Path) -> list[int]:
    """The steps of the rows that hold a training loss, in file order."""
    return [int(r["step"]) for r in _log(run_dir) if r.get("train/loss")]


def _rows_per_step_and_kind(run_dir: Path) -> Counter[tuple[str, str]]:
    """How often each (step, first logged key) row occurs: each must occur once."""
    counts: Counter[tuple[str, str]] = Counter()
    for r in _log(run_dir):
        keys = sorted(k for k, v in r.items() if v and k not in ("step", "epoch"))
        counts[(r["step"], keys[0])] += 1
    return counts


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ontrack.cli", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


@pytest.mark.slow
def test_sigint_saves_a_checkpoint_and_the_same_command_resumes_each_step_once(
    tmp_path: Path,
) -> None:
    run_dir = tmp_path / "run"
    overrides = [
        *SMALL,
        "trainer.max_steps=3000",  # far more than the test waits for
        "trainer.checkpoint_every_n_steps=1000",  # no periodic checkpoint before the signal
        f"run_dir={run_dir}",
    ]
    proc = subprocess.Popen(
        _cli("train", *overrides), stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env()
    )
    try:
        deadline = time.monotonic() + 120
        while len(_train_steps(run_dir) if (run_dir / "logs" / "metrics.csv").exists() else []) < 3:
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"no training steps logged: {proc.communicate()[1].decode()[-2000:]}")
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    message = err.decode().strip().splitlines()
    assert proc.returncode == 130, message
    last = run_dir / "checkpoints" / "last.ckpt"
    saved_at = int(torch.load(last, map_location="cpu", weights_only=False)["global_step"])
    assert 3 <= saved_at < 3000
    assert message[-1] == (
        f"ontrack train: interrupted by SIGINT at step {saved_at}: saved {last}; to resume, run "
        f"the same command again (or: ontrack train {' '.join(overrides[:-1])} resume=true "
        f"run_dir={run_dir})"
    )
    assert sorted(p.name for p in last.parent.iterdir()) == ["best.ckpt", "last.ckpt"]  # no temp
    assert not (run_dir / LOCK_FILE).exists() and not (run_dir / "metrics.json").exists()
    assert _train_steps(run_dir) == list(range(saved_at)), "every step up to the save, once"

    # The same command (shorter budget: trainer settings may change) resumes from the saved step.
    resumed = [*overrides[:-1], f"trainer.max_steps={saved_at + 4}", f"run_dir={run_dir}"]
    done = subprocess.run(_cli("train", *resumed), capture_output=True, env=_env(), timeout=300)
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    assert _train_steps(run_dir) == list(range(saved_at + 4)), "each step logged once"
    assert max(_rows_per_step_and_kind(run_dir).values()) == 1


class _FailAt(Callback):
    """Stops training with an error at a given step (a kill that Lightning sees)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_start(self, trainer: object, *args: object) -> None:
        if trainer.global_step == self.step:  # type: ignore[attr-defined]
            raise RuntimeError("killed")


def test_run_killed_before_its_first_checkpoint_restarts_with_an_empty_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    overrides = [*SMALL, "trainer.max_steps=4", "trainer.checkpoint_every_n_steps=100"]
    settings, cfg = prepare_run([*overrides, f"run_dir={run_dir}"])
    with pytest.raises(RuntimeError, match="killed"):
        train(settings, cfg, callbacks=[_FailAt(3)], print_summary=False)
    assert not settings.last_checkpoint.exists()
    assert _train_steps(run_dir) == [0, 1, 2]
    config = (run_dir / "config.yaml").read_bytes()

    # Another model on the unfinished run: refused in one line, nothing written.
    assert main(["train", *overrides, "model=wayformer_tiny", f"run_dir={run_dir}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "model.name: saved 'autobots', now 'wayformer'" in err
    assert (run_dir / "config.yaml").read_bytes() == config
    assert main(["train", *overrides, "data.batch_size=8", f"run_dir={run_dir}"]) == 2
    assert "data.batch_size: saved 4, now 8" in capsys.readouterr().err
    assert (run_dir / "config.yaml").read_bytes() == config

    # The same run again starts at step 0 and its log holds each step once.
    assert main(["train", *overrides, f"run_dir={run_dir}"]) == 0
    assert _train_steps(run_dir) == [0, 1, 2, 3]
    assert max(_rows_per_step_and_kind(run_dir).values()) == 1


def test_a_step_budget_shows_no_negative_epoch_and_show_prints_what_the_run_uses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ontrack.training.trainer import RunProgressBar, build_trainer

    settings, _ = prepare_run([*TINY, "trainer.max_steps=7", f"run_dir={tmp_path / 'r'}"])
    shown = replace(settings, trainer=replace(settings.trainer, enable_progress_bar=True))
    trainer = build_trainer(shown)
    bar = trainer.progress_bar_callback
    assert isinstance(bar, RunProgressBar)
    bar._trainer = trainer  # what Lightning's setup sets
    assert bar._get_train_description(1).strip() == "Epoch 1 (step budget 7)"

    assert main(["train", "--show", *TINY, "trainer.max_steps=7", "run_dir=x"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["trainer"]["max_epochs"] == settings.trainer.max_epochs == -1
    assert printed["trainer"]["max_steps"] == 7
    waymo, _ = prepare_run(["data=waymo_samples", "model=autobots_tiny", "run_dir=x"])
    assert main(["train", "--show", "data=waymo_samples", "model=autobots_tiny", "run_dir=x"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["kwargs"]["future_steps"] == waymo.model.kwargs["future_steps"] == 80
    assert not Path("x").exists()


def test_a_run_directory_another_process_holds_is_never_shared(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """This process holds the claim of a run directory (as a running ``ontrack train`` does):
    an explicit run_dir is an error naming the holder, an automatic name takes the next one."""
    monkeypatch.chdir(tmp_path)
    steps = ["trainer.max_steps=1"]
    held = tmp_path / "held"
    held.mkdir()
    lock = OutputLock.acquire(held / LOCK_FILE, str(held))
    try:
        assert main(["train", *TINY, *steps, f"run_dir={held}"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"ontrack train: configuration error: run_dir: {held}: being ")
        assert f"pid {os.getpid()}" in err and len(err.splitlines()) == 1
        assert sorted(p.name for p in held.iterdir()) == [LOCK_FILE]

        settings, _ = prepare_run([*TINY, *steps])
        auto = settings.run_dir
        auto.mkdir(parents=True)
        auto_lock = OutputLock.acquire(auto / LOCK_FILE, str(auto))
        try:
            assert main(["train", *TINY, *steps]) == 0
        finally:
            auto_lock.release(remove=True)
        assert f"this run: {auto.name}-2" in capsys.readouterr().err.replace("runs/", "")
        assert (auto.with_name(f"{auto.name}-2") / "metrics.json").is_file()
        assert not any(auto.iterdir())  # the held directory was never written into
    finally:
        lock.release(remove=True)


@pytest.mark.slow
def test_two_identical_trainings_started_together_get_two_directories(tmp_path: Path) -> None:
    command = _cli("train", *SMALL, "trainer.max_steps=6", "trainer.checkpoint_every_n_steps=2")
    procs = [
        subprocess.Popen(command, cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
        for _ in range(2)
    ]  # fmt: skip
    errors = [p.communicate(timeout=300)[1].decode() for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    runs = sorted((tmp_path / "runs").iterdir())
    assert len(runs) == 2 and runs[1].name == f"{runs[0].name}-2"
    for run in runs:
        assert (run / "metrics.json").is_file() and not (run / LOCK_FILE).exists()
        assert _train_steps(run) == list(range(6)), run

    explicit = tmp_path / "one"
    command = [*command, f"run_dir={explicit}"]
    procs = [
        subprocess.Popen(command, cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
        for _ in range(2)
    ]  # fmt: skip
    errors = [p.communicate(timeout=300)[1].decode() for p in procs]
    assert sorted(p.returncode for p in procs) == [0, 2], errors
    loser = errors[[p.returncode for p in procs].index(2)].strip()
    assert len(loser.splitlines()) == 1 and loser.startswith("ontrack train: configuration error")
    assert "being written by pid" in loser or "is a finished run" in loser, loser
    assert _train_steps(explicit) == list(range(6))
