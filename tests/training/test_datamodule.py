"""The Lightning data module: its split by recording, batches, offline default, cache path."""

from __future__ import annotations

from pathlib import Path

import torch

from ontrack.data.batch import AgentBatch
from ontrack.data.split import SPLIT_STATE
from ontrack.training.datamodule import SampleDataModule


def test_offline_synthetic_split_by_scene() -> None:
    dm = SampleDataModule(synthetic_scenes=24, val_fraction=0.3, batch_size=4)
    dm.prepare_data()
    dm.setup("fit")
    assert dm.train_set is not None and dm.val_set is not None
    assert len(dm.train_set) > 0 and len(dm.val_set) > 0  # type: ignore[arg-type]
    assert not dm.train_keys & dm.val_keys
    batch = next(iter(dm.train_dataloader()))
    assert isinstance(batch, AgentBatch) and batch.batch_size == 4
    assert batch.future.dtype == torch.float32
    moved = dm.transfer_batch_to_device(batch, torch.device("cpu"), 0)
    assert isinstance(moved, AgentBatch)


def test_cached_split_no_recording_in_both(tmp_path: Path) -> None:
    dm = SampleDataModule("synthetic:20:4", tmp_path, val_fraction=0.5, batch_size=8)
    dm.prepare_data()
    dm.setup("fit")
    assert dm.cache_path().is_dir()
    train = {s.extras["split_key"] for s in dm.train_set}  # type: ignore[union-attr]
    val = {s.extras["split_key"] for s in dm.val_set}  # type: ignore[union-attr]
    assert train and val and not train & val
    assert train == dm.train_keys and val == dm.val_keys
    n = sum(b.batch_size for b in dm.val_dataloader())
    assert n == len(dm.val_set)  # type: ignore[arg-type]


def test_real_windows_of_one_recording_stay_together(sample_data: Path) -> None:
    dm = SampleDataModule(sample_data / "argoverse2" / "logs", val_fraction=0.5, split_seed=1)
    dm.setup()
    train = {s.scenario_id for s in dm.train_set}  # type: ignore[union-attr]
    val = {s.scenario_id for s in dm.val_set}  # type: ignore[union-attr]
    assert not train & val and len(train | val) == 3


def test_real_logs_split_three_ways(sample_data: Path) -> None:
    logs = sample_data / "argoverse2" / "logs"
    dm = SampleDataModule(logs, val_fraction=0.34, test_fraction=0.33, split_seed=0)
    dm.setup()
    sides = [dm.train_keys, dm.val_keys, dm.test_keys]
    assert [len(k) for k in sides] == [1, 1, 1] and len(set().union(*sides)) == 3
    assert dm.test_set is not None and len(dm.test_set) > 0  # type: ignore[arg-type]
    assert {s.extras["split_key"] for s in dm.test_set} == dm.test_keys  # type: ignore[attr-defined]
    state = dm.state_dict()[SPLIT_STATE]
    assert state["test_fraction"] == 0.33 and state["samples"]["test"] == len(dm.test_set)  # type: ignore[arg-type]
