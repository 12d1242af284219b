"""The training data module: :class:`SampleDataModule` with exact distributed validation.

Lightning's default distributed sampler pads the validation set with repeated samples so every
process gets the same number; that changes the metrics. :class:`TrainingDataModule` gives each
process a disjoint, unpadded shard of the validation set instead
(:class:`~lightning.pytorch.overrides.distributed.UnrepeatedDistributedSampler`), so with the
sum / count metric states the validation metrics of ``N`` processes equal those of one.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader

from ontrack.data.batch import AgentBatch
from ontrack.data.samples import SampleConfig, collate_samples
from ontrack.training.datamodule import SampleDataModule, _worker_init
from ontrack.training.settings import DataSettings

__all__ = ["TrainingDataModule", "build_datamodule", "run_sample_config"]


class TrainingDataModule(SampleDataModule):
    """:class:`SampleDataModule` whose validation set is sharded without padding under DDP."""

    def val_dataloader(self) -> DataLoader[AgentBatch]:
        """Validation batches; each process gets a disjoint unpadded shard when distributed."""
        if not (dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().val_dataloader()
        if self.val_set is None:
            raise RuntimeError("call setup() first")
        sampler: Any = UnrepeatedDistributedSampler(self.val_set, shuffle=False)
        loader: DataLoader[Any] = DataLoader(
            self.val_set,
            batch_size=self.batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            collate_fn=partial(collate_samples, dtype=self.dtype),
            worker_init_fn=_worker_init if self.num_workers > 0 else None,
            persistent_workers=self.num_workers > 0,
        )
        return loader


def run_sample_config(data: DataSettings, future_steps: int | None = None) -> SampleConfig:
    """The sample settings a run cuts its samples with: ``data.sample``, then the defaults.

    Args:
        data: data settings.
        future_steps: the model's horizon; used when ``data.sample.future_steps`` is not set.
    """
    sample = dict(data.sample)
    if future_steps is not None:
        sample.setdefault("future_steps", future_steps)
    return SampleConfig(**sample)


def build_datamodule(
    data: DataSettings, *, future_steps: int | None = None, dtype: torch.dtype = torch.float32
) -> TrainingDataModule:
    """The data module of a :class:`DataSettings`.

    Args:
        data: data settings.
        future_steps: the model's horizon; overrides ``data.sample.future_steps`` when that is
            not set explicitly.
        dtype: floating dtype of the batches.
    """
    from ontrack.data.cache import ReaderOptions

    map_root = data.nuscenes_map_root

    return TrainingDataModule(
        data.source,
        data.cache_dir,
        run_sample_config(data, future_steps),
        format=data.format,  # type: ignore[arg-type]
        # resolved as the command line resolves --nuscenes-map-root: the same cache key
        reader_options=ReaderOptions(
            nuscenes_map_root=None if map_root is None else str(Path(map_root).resolve())
        ),
        batch_size=data.batch_size,
        num_workers=data.num_workers,
        val_fraction=data.val_fraction,
        split_seed=data.split_seed,
        test_fraction=data.test_fraction,
        synthetic_scenes=data.synthetic_scenes,
        synthetic_seed=data.synthetic_seed,
        dtype=dtype,
    )
