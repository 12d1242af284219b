"""A Lightning ``LightningDataModule`` over a sample cache, or over synthetic scenes offline.

Train and validation are split **by recording**, never by window: every sample carries a split
key (:func:`~ontrack.data.samples.split_key`: the nuScenes scene, the Argoverse 2 log or
scenario, the synthetic seed), and a keyed hash of it decides the split, so all windows of one
recording land on the same side and the assignment does not depend on which other recordings
are present.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from ontrack.data.batch import AgentBatch
from ontrack.data.cache import (
    ReaderOptions,
    SampleDataset,
    SourceFormat,
    cache_key,
    iter_unit_samples,
    list_units,
    prepare_cache,
)
from ontrack.data.samples import AgentSample, SampleConfig, collate_samples

__all__ = ["SampleDataModule", "SampleListDataset", "assign_split", "split_indices"]


def assign_split(key: str, val_fraction: float, seed: int = 0) -> str:
    """``"val"`` or ``"train"`` for a split key, by a keyed hash (stable across runs/machines).

    Args:
        key: the recording's split key.
        val_fraction: expected fraction of recordings in validation, in [0, 1].
        seed: changes the assignment.
    """
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction: expected a number in [0, 1], got {val_fraction}")
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    u = int.from_bytes(digest, "big") / 2.0**64
    return "val" if u < val_fraction else "train"


def split_indices(
    keys: Sequence[str], val_fraction: float, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Indices of the train and validation samples, given each sample's split key."""
    memo: dict[str, str] = {}
    train: list[int] = []
    val: list[int] = []
    for i, k in enumerate(keys):
        side = memo.get(k)
        if side is None:
            side = memo[k] = assign_split(k, val_fraction, seed)
        (val if side == "val" else train).append(i)
    return train, val


class SampleListDataset(Dataset[AgentSample]):
    """Samples held in memory (the offline default and small sources)."""

    def __init__(self, samples: Sequence[AgentSample]) -> None:
        self.samples = list(samples)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> AgentSample:
        return self.samples[i]


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)


class SampleDataModule(L.LightningDataModule):
    """Batches of :class:`~ontrack.data.batch.AgentBatch` for training and validation.

    With ``cache_dir`` the samples come from a cache prepared by
    :func:`~ontrack.data.cache.prepare_cache` (in :meth:`prepare_data`, reusing a complete cache);
    without it they are extracted in memory in :meth:`setup` (fine for synthetic scenes and the
    small sample data). ``source=None`` means ``synthetic_scenes`` synthetic scenes, so the module
    works offline with no data at all.

    Args:
        source: a path or ``"synthetic:N[:SEED]"``; None for synthetic scenes.
        cache_dir: cache root, or None to extract in memory.
        config: sample settings.
        format: force a source format.
        reader_options: reader settings.
        batch_size: samples per batch.
        num_workers: DataLoader worker processes.
        val_fraction: expected fraction of recordings (not windows) in validation.
        split_seed: seed of the recording -> split hash.
        synthetic_scenes: number of synthetic scenes when ``source`` is None.
        synthetic_seed: their base seed.
        prepare_workers: worker processes for cache preparation.
        dtype: floating dtype of the batches.
    """

    def __init__(
        self,
        source: str | os.PathLike[str] | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        config: SampleConfig | None = None,
        *,
        format: SourceFormat = "auto",
        reader_options: ReaderOptions | None = None,
        batch_size: int = 32,
        num_workers: int = 0,
        val_fraction: float = 0.2,
        split_seed: int = 0,
        synthetic_scenes: int = 64,
        synthetic_seed: int = 0,
        prepare_workers: int = 0,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
        self.source = (
            str(source) if source is not None else f"synthetic:{synthetic_scenes}:{synthetic_seed}"
        )
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.config = config or SampleConfig()
        self.format: SourceFormat = format
        self.reader_options = reader_options or ReaderOptions()
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.val_fraction = val_fraction
        self.split_seed = split_seed
        self.prepare_workers = prepare_workers
        self.dtype = dtype
        self.train_set: Dataset[AgentSample] | None = None
        self.val_set: Dataset[AgentSample] | None = None
        self.train_keys: set[str] = set()
        self.val_keys: set[str] = set()

    def cache_path(self) -> Path:
        """The cache directory ``<cache_dir>/<key>`` for the current settings."""
        if self.cache_dir is None:
            raise ValueError("cache_dir: this data module extracts in memory (cache_dir=None)")
        units, _, map_root = list_units(self.source, self.format, self.reader_options)
        key, _ = cache_key(units, self.config, self.reader_options, map_root)
        return self.cache_dir / key

    def prepare_data(self) -> None:
        """Prepare (or reuse) the cache; nothing to do for in-memory extraction."""
        if self.cache_dir is not None:
            prepare_cache(
                self.source,
                self.cache_dir,
                self.config,
                format=self.format,
                options=self.reader_options,
                workers=self.prepare_workers,
            )

    def setup(self, stage: str | None = None) -> None:
        """Load (or extract) the samples and split them by recording."""
        if self.train_set is not None:
            return
        if self.cache_dir is not None:
            full = SampleDataset(self.cache_path())
            keys = full.split_keys()
            train_idx, val_idx = split_indices(keys, self.val_fraction, self.split_seed)
            self.train_set, self.val_set = full.subset(train_idx), full.subset(val_idx)
        else:
            units, _, map_root = list_units(self.source, self.format, self.reader_options)
            samples = [
                s
                for _, got, _ in iter_unit_samples(
                    units, self.config, self.reader_options, map_root
                )
                for s in got
            ]
            keys = [str(s.extras["split_key"]) for s in samples]
            train_idx, val_idx = split_indices(keys, self.val_fraction, self.split_seed)
            self.train_set = SampleListDataset([samples[i] for i in train_idx])
            self.val_set = SampleListDataset([samples[i] for i in val_idx])
        self.train_keys = {keys[i] for i in train_idx}
        self.val_keys = {keys[i] for i in val_idx}

    def _loader(self, dataset: Dataset[AgentSample] | None, shuffle: bool) -> DataLoader[Any]:
        if dataset is None:
            raise RuntimeError("call setup() first")
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=partial(collate_samples, dtype=self.dtype),
            worker_init_fn=_worker_init if self.num_workers > 0 else None,
            persistent_workers=self.num_workers > 0,
        )

    def transfer_batch_to_device(
        self, batch: Any, device: torch.device, dataloader_idx: int
    ) -> Any:
        """Move an :class:`AgentBatch` (a frozen dataclass with map containers) to ``device``."""
        if isinstance(batch, AgentBatch):
            return batch.to(device)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)

    def train_dataloader(self) -> DataLoader[AgentBatch]:
        """Shuffled training batches."""
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> DataLoader[AgentBatch]:
        """Validation batches in order."""
        return self._loader(self.val_set, shuffle=False)
