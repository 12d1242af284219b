"""A Lightning ``LightningDataModule`` over a sample cache, or over synthetic scenes offline.

Train and validation are split **by recording**, never by window: every sample carries a split
key (:func:`~ontrack.data.samples.split_key`: the nuScenes scene, the Argoverse 2 log or
scenario, the synthetic seed), and a keyed hash of it decides the split, so all windows of one
recording land on the same side and the assignment does not depend on which other recordings
are present.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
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

__all__ = [
    "EmptySplitError",
    "SampleDataModule",
    "SampleListDataset",
    "Split",
    "assign_split",
    "split_indices",
    "split_with_fallback",
]


def assign_split(key: str, val_fraction: float, seed: int = 0) -> str:
    """``"val"`` or ``"train"`` for a split key, by a keyed hash (stable across runs/machines).

    Args:
        key: the recording's split key.
        val_fraction: expected fraction of recordings in validation, in [0, 1].
        seed: changes the assignment.
    """
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction: expected a number in [0, 1], got {val_fraction}")
    return "val" if _hash_unit(key, seed) < val_fraction else "train"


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


class EmptySplitError(ValueError):
    """A split that training or evaluation needs would be empty; the message says how to fix it."""


@dataclass(frozen=True)
class Split:
    """The train / validation indices and how they were made.

    Attributes:
        train: indices of the training samples.
        val: indices of the validation samples.
        by: ``"recording"`` (every window of a recording on one side) or ``"window"`` (the
            fallback for a source of one recording: its last windows in time validate).
        note: what the fallback did, for the user (None when the hash split was used as is).
    """

    train: list[int]
    val: list[int]
    by: str = "recording"
    note: str | None = None


def split_with_fallback(
    keys: Sequence[str],
    val_fraction: float,
    seed: int = 0,
    *,
    order: Sequence[float] | None = None,
) -> Split:
    """:func:`split_indices`, never leaving a side empty without saying so.

    When the recording hash leaves one side empty but there are two or more recordings, the
    recording nearest the threshold moves over (still no window of one recording on both
    sides). A source of one recording (e.g. the 43 nuScenes samples of one scene) is split by
    window instead: its last ``ceil(val_fraction * n)`` windows by ``order`` (the current time
    step) validate; those windows overlap the training ones in time, which ``note`` says.

    Args:
        keys: each sample's split key.
        val_fraction: fraction of recordings in validation, in (0, 1]; 1 puts every sample in
            validation (for evaluation; training then has nothing to learn from).
        seed: seed of the hash.
        order: per-sample sort key of the window fallback (default: sample order).

    Raises:
        EmptySplitError: no samples, ``val_fraction`` 0 (no validation set), or fewer than two
            samples (no way to have both sides).
    """
    if not keys:
        raise EmptySplitError("data: the source gave no samples (see 'ontrack data inspect')")
    if val_fraction <= 0:
        raise EmptySplitError(
            "data.val_fraction: 0 leaves the validation split empty; the metrics and best.ckpt "
            "need one (e.g. data.val_fraction=0.2)"
        )
    if len(keys) < 2:
        raise EmptySplitError(
            f"data: {len(keys)} sample cannot be split into training and validation"
        )
    if val_fraction >= 1:  # explicit: everything validates (evaluation only)
        return Split([], list(range(len(keys))))
    train, val = split_indices(keys, val_fraction, seed)
    if train and val:
        return Split(train, val)
    recordings = sorted(set(keys), key=lambda k: _hash_unit(k, seed))
    if len(recordings) >= 2:
        moved = recordings[0] if not val else recordings[-1]
        side = "validation" if not val else "training"
        val_keys = {k for k in keys if assign_split(k, val_fraction, seed) == "val"}
        val_keys = val_keys | {moved} if not val else val_keys - {moved}
        train = [i for i, k in enumerate(keys) if k not in val_keys]
        val = [i for i, k in enumerate(keys) if k in val_keys]
        note = (
            f"the recording split (val_fraction={val_fraction}) left the {side} split empty; "
            f"recording {moved!r} ({sum(k == moved for k in keys)} samples) moved to it"
        )
        return Split(train, val, "recording", note)
    sort_key = list(order) if order is not None else list(range(len(keys)))
    ranked = sorted(range(len(keys)), key=lambda i: (sort_key[i], i))
    n_val = min(max(math.ceil(val_fraction * len(keys)), 1), len(keys) - 1)
    val = sorted(ranked[len(keys) - n_val :])
    train = sorted(ranked[: len(keys) - n_val])
    note = (
        f"all {len(keys)} samples come from one recording ({recordings[0]!r}); split by window "
        f"instead: its last {n_val} windows in time validate (they overlap the training "
        "windows in time, so validation is not independent of training)"
    )
    return Split(train, val, "window", note)


def _hash_unit(key: str, seed: int) -> float:
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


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
        self.split: Split | None = None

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
        """Load (or extract) the samples and split them (see :func:`split_with_fallback`).

        Raises:
            EmptySplitError: when a side would be empty and no fallback applies.
        """
        if self.train_set is not None:
            return
        if self.cache_dir is not None:
            full = SampleDataset(self.cache_path())
            keys = full.split_keys()
            split = split_with_fallback(keys, self.val_fraction, self.split_seed)
            train_idx, val_idx = split.train, split.val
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
            order = [s.timestamp for s in samples]
            split = split_with_fallback(keys, self.val_fraction, self.split_seed, order=order)
            train_idx, val_idx = split.train, split.val
            self.train_set = SampleListDataset([samples[i] for i in train_idx])
            self.val_set = SampleListDataset([samples[i] for i in val_idx])
        self.train_keys = {keys[i] for i in train_idx}
        self.val_keys = {keys[i] for i in val_idx}
        self.split = split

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
