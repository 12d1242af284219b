"""``data=waymo_samples``: the 8 s horizon reaches the model, the split has both sides, a run
with the offroad loss on road edges trains and evaluates."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ontrack.training.data import build_datamodule
from ontrack.training.run import prepare_run, train
from ontrack.training.settings import ConfigError

WAYMO = [
    "data=waymo_samples",
    "model=autobots_tiny",
    "aux=offroad",
    "trainer.enable_progress_bar=false",
    "trainer.num_threads=1",
]


def test_model_horizon_follows_the_data(tmp_path: Path) -> None:
    settings, _ = prepare_run([*WAYMO, f"run_dir={tmp_path}"])
    assert settings.data.sample["future_steps"] == 80
    assert settings.model.kwargs["future_steps"] == 80
    with pytest.raises(ConfigError, match=r"model\.kwargs\.future_steps"):
        prepare_run([*WAYMO, "+model.kwargs.future_steps=60", f"run_dir={tmp_path}"])


def test_split_puts_one_scenario_on_each_side(tmp_path: Path) -> None:
    settings, _ = prepare_run([*WAYMO, f"run_dir={tmp_path}"])
    dm = build_datamodule(settings.data, future_steps=80)
    dm.setup()
    assert dm.train_set is not None and dm.val_set is not None
    assert len(dm.train_set) == len(dm.val_set) == 8  # type: ignore[arg-type]
    assert len(dm.train_keys) == len(dm.val_keys) == 1 and dm.train_keys != dm.val_keys


def test_offroad_run_on_road_edges_trains_and_evaluates(tmp_path: Path) -> None:
    settings, cfg = prepare_run([*WAYMO, "trainer.max_steps=2", f"run_dir={tmp_path}"])
    result = train(settings, cfg, print_summary=False)
    assert result.global_step == 2
    for name in ("min_ade", "offroad", "offroad_point_rate"):
        assert math.isfinite(result.metrics[name]), name
    assert (tmp_path / "metrics.json").is_file()
