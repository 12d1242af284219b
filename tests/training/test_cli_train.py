"""``ontrack train`` / ``ontrack finetune`` end to end with tiny overrides."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from ontrack.cli import main
from ontrack.metrics import METRICS

from .conftest import TINY


@pytest.mark.parametrize(
    ("model", "aux"), [("autobots_tiny", "offroad"), ("wayformer_tiny", "all")]
)
def test_train_end_to_end(
    model: str, aux: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    overrides = [
        *TINY,
        f"model={model}",
        f"aux={aux}",
        "trainer.max_steps=3",
        "trainer.checkpoint_every_n_steps=2",
        f"run_dir={run_dir}",
    ]
    assert main(["train", *overrides]) == 0
    out = capsys.readouterr().out
    assert "min_ade" in out and "maneuver_coverage" in out  # the summary table
    for name in ("config.yaml", "metrics.json", "checkpoints/last.ckpt", "logs/metrics.csv"):
        assert (run_dir / name).is_file(), name
    assert (run_dir / "checkpoints" / "best.ckpt").is_file()
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert saved["aux"]["type"] == aux and saved["eval"]["coverage_threshold"] == 4.0
    result = json.loads((run_dir / "metrics.json").read_text())
    assert result["global_step"] == 3
    assert set(METRICS) | {"maneuver_coverage"} <= set(result["metrics"])
    assert result["evaluation"]["miss_threshold"] == 2.0
    header = (run_dir / "logs" / "metrics.csv").read_text().splitlines()[0]
    assert "val/min_ade" in header and "train/loss" in header


def test_finetune_command(base_checkpoint: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "ft"
    overrides = [*TINY, "aux=diversity", "finetune.max_steps=2", f"run_dir={run_dir}"]
    assert main(["finetune", str(base_checkpoint), *overrides]) == 0
    result = json.loads((run_dir / "metrics.json").read_text())
    assert result["global_step"] == 2 and result["aux"]["type"] == "diversity"
