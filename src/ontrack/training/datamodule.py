"""A Lightning ``LightningDataModule`` over a sample cache, or over synthetic scenes offline.

Train, validation and test are split by recording (:mod:`ontrack.data.split`); the split's
settings and fallback moves go into the module's state, and so into checkpoints, for
evaluation (:class:`~ontrack.data.split.RunSplit`).

It is part of training (the ``train`` extra), so that the data layer needs no Lightning.
"""

from __future__ import annotations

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
from ontrack.data.split import SIDES, SPLIT_STATE, Split, split_with_fallback

__all__ = ["SampleDataModule", "SampleListDataset"]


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
        test_fraction: expected fraction of recordings held out for testing: never trained
            or validated on (``ontrack evaluate CKPT --split test`` scores them); 0 (the
            default) leaves every recording where it was without a test side.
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
        test_fraction: float = 0.0,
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
        self.test_fraction = test_fraction
        self.prepare_workers = prepare_workers
        self.dtype = dtype
        self.train_set: Dataset[AgentSample] | None = None
        self.val_set: Dataset[AgentSample] | None = None
        self.test_set: Dataset[AgentSample] | None = None
        self.train_keys: set[str] = set()
        self.val_keys: set[str] = set()
        self.test_keys: set[str] = set()
        self.split: Split | None = None

    def cache_path(self) -> Path:
        """The cache directory ``<cache_dir>/<key>`` for the current settings."""
        if self.cache_dir is None:
            raise ValueError("cache_dir: this data module extracts in memory (cache_dir=None)")
        units, _, map_root = list_units(self.source, self.format, self.reader_options)
        key, _ = cache_key(units, self.config, self.reader_options, map_root)
        return self.cache_dir / key

    def prepare_data(self) -> None:
        """Prepare (or reuse) the cache; nothing to do for in-memory extraction.

        Runs started together on one cache (a study's ``--jobs``) wait for the one preparing it
        and then read its shards.
        """
        if self.cache_dir is not None:
            prepare_cache(
                self.source,
                self.cache_dir,
                self.config,
                format=self.format,
                options=self.reader_options,
                workers=self.prepare_workers,
                wait=True,
            )

    def setup(self, stage: str | None = None) -> None:
        """Load (or extract) the samples and split them by recording.

        The split is :func:`~ontrack.data.split.split_with_fallback`'s.

        Raises:
            ~ontrack.data.split.EmptySplitError: when a side would be empty and no fallback applies.
        """
        if self.train_set is not None:
            return
        if self.cache_dir is not None:
            full = SampleDataset(self.cache_path())
            keys = full.split_keys()
            split = split_with_fallback(
                keys, self.val_fraction, self.split_seed, test_fraction=self.test_fraction
            )
            self.train_set, self.val_set = full.subset(split.train), full.subset(split.val)
            self.test_set = full.subset(split.test)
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
            order = [s.timestamp for s in samples]
            split = split_with_fallback(
                keys,
                self.val_fraction,
                self.split_seed,
                order=order,
                test_fraction=self.test_fraction,
            )
            self.train_set = SampleListDataset([samples[i] for i in split.train])
            self.val_set = SampleListDataset([samples[i] for i in split.val])
            self.test_set = SampleListDataset([samples[i] for i in split.test])
        self.train_keys = {keys[i] for i in split.train}
        self.val_keys = {keys[i] for i in split.val}
        self.test_keys = {keys[i] for i in split.test}
        self.split = split

    def state_dict(self) -> dict[str, Any]:
        """The split's settings and fallback moves (Lightning stores them in checkpoints).

        ``{SPLIT_STATE: {"val_fraction", "test_fraction", "seed", "by", "moved", "samples"}}``
        (:data:`~ontrack.data.split.SPLIT_STATE`): with them
        :meth:`~ontrack.data.split.RunSplit.from_checkpoint` gives every recording the side it
        had in training. Empty before :meth:`setup`.
        """
        if self.split is None:
            return {}
        return {
            SPLIT_STATE: {
                "val_fraction": self.val_fraction,
                "test_fraction": self.test_fraction,
                "seed": self.split_seed,
                "by": self.split.by,
                "moved": dict(sorted(self.split.moved.items())),
                "samples": {side: len(self.split.side(side)) for side in SIDES},
            }
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Nothing to restore: :meth:`setup` recomputes the same split from the settings."""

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
