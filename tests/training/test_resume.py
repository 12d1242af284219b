"""Kill a training run with SIGKILL mid-epoch, resume it, check nothing restarted."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from lightning.pytorch.callbacks import Callback

from ontrack.training.run import prepare_run, train
from ontrack.training.settings import ConfigError

from .conftest import TINY

TOTAL = 40
EVERY = 2


class _FirstStep(Callback):
    def __init__(self) -> None:
        self.first: int | None = None

    def on_train_batch_start(self, trainer: object, *args: object) -> None:  # type: ignore[override]
        if self.first is None:
            self.first = int(trainer.global_step)  # type: ignore[attr-defined]


def _overrides(run_dir: Path) -> list[str]:
    # 12 training samples in batches of 4: 3 steps per epoch; a checkpoint every 2 steps, so
    # checkpoints (and the kill) fall mid-epoch.
    return [
        *TINY,
        "data.batch_size=4",
        f"trainer.max_steps={TOTAL}",
        f"trainer.checkpoint_every_n_steps={EVERY}",
        "trainer.check_val_every_n_epoch=5",
        f"run_dir={run_dir}",
    ]


@pytest.mark.slow
def test_sigkill_then_resume_continues_the_step_counter(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "ontrack.cli", "train", *_overrides(run_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        logs = run_dir / "logs" / "metrics.csv"
        while not (last.exists() and logs.exists()):
            if proc.poll() is not None:
                pytest.fail(f"training exited early: {proc.stderr.read().decode()[-2000:]}")  # type: ignore[union-attr]
            if time.monotonic() > deadline:
                pytest.fail("no checkpoint appeared within 120 s")
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    killed_at = int(torch.load(last, map_location="cpu", weights_only=False)["global_step"])
    assert 0 < killed_at < TOTAL, killed_at
    print(f"killed at step {killed_at}")
    assert not (run_dir / "metrics.json").exists()
    logged_before = _logged_steps(logs)
    assert logged_before

    # Same command again: resume=auto finds last.ckpt.
    settings, cfg = prepare_run(_overrides(run_dir))
    first = _FirstStep()
    result = train(settings, cfg, callbacks=[first], print_summary=False)
    assert result.resumed_from == str(last)
    assert first.first == killed_at, "the step counter continued from the checkpoint"
    assert result.global_step == TOTAL
    final = torch.load(last, map_location="cpu", weights_only=False)
    assert final["global_step"] == TOTAL
    logged_after = _logged_steps(logs)
    assert logged_before <= logged_after, "the rows logged before the kill are kept"
    assert max(int(step) for step, _ in logged_after) >= TOTAL - 1

    # A finished run is never re-entered, not even with resume=true.
    with pytest.raises(ConfigError, match="resume=true continues only an unfinished run"):
        prepare_run([*_overrides(run_dir), "resume=true"])


def _logged_steps(path: Path) -> set[tuple[str, str]]:
    with open(path, newline="") as handle:
        return {(r["step"], r["train/loss"]) for r in csv.DictReader(handle) if r.get("train/loss")}
