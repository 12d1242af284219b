"""DDP on CPU (2 processes, gloo): validation metrics equal a single-process run."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from ontrack.training.data import build_datamodule
from ontrack.training.datamodule import SampleListDataset
from ontrack.training.run import build_module, build_trainer, prepare_run

NUM_SAMPLES = 15  # odd: the two shards differ in size, and nothing may be padded


@pytest.mark.slow
def test_ddp_validation_equals_single_process(sample_data: Path, tmp_path: Path) -> None:
    base = [
        "data=nuscenes_samples",
        f"data.source={sample_data / 'nuscenes-prediction-samples'}",
        "data.val_fraction=1.0",
        "data.batch_size=4",
        "model=autobots_tiny",
        "aux=all",
        "trainer.enable_progress_bar=false",
        f"run_dir={tmp_path / 'run'}",
    ]
    settings, cfg = prepare_run(base)
    torch.manual_seed(0)
    module = build_module(settings, cfg)
    dm = build_datamodule(settings.data, future_steps=module.model.future_steps)
    dm.setup()  # extract once here; the spawned processes get the samples pickled
    assert dm.val_set is not None and len(dm.val_set) >= NUM_SAMPLES  # type: ignore[arg-type]
    dm.val_set = SampleListDataset([dm.val_set[i] for i in range(NUM_SAMPLES)])

    single = build_trainer(settings, logger=False)
    (expected,) = single.validate(module, datamodule=dm, verbose=False)

    ddp_settings, _ = prepare_run(
        [*base, "trainer.devices=2", "trainer.strategy=ddp_spawn", "trainer.num_threads=1"]
    )
    assert ddp_settings.trainer.devices == 2
    ddp = build_trainer(ddp_settings, logger=False)
    (got,) = ddp.validate(module, datamodule=dm, verbose=False)
    assert ddp.world_size == 2

    names = [k for k in expected if k.startswith("val/")]
    assert {"val/min_ade", "val/offroad", "val/direction", "val/diversity"} <= set(names)
    for name in names:
        a, b = float(expected[name]), float(got[name])
        assert math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-6), (name, a, b)
