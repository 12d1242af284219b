"""Reading a cache: :class:`SampleDataset`, memory-mapped shard by shard on first use."""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ontrack.data.cache.compact_decode import ShardColumns
from ontrack.data.cache.shards import (
    CacheError,
    decode_extras,
    mmap_npz,
    read_manifest,
    samples_from_arrays,
    verify_shard,
)
from ontrack.data.counts import NoSamplesError, SourceCounts, describe_skips
from ontrack.data.samples import AgentSample


class SampleDataset(torch.utils.data.Dataset[AgentSample]):
    """Samples of a prepared cache, memory-mapped shard by shard on first use.

    Each process (e.g. each DataLoader worker) maps the shards it touches lazily and keeps at
    most ``max_open_shards`` mapped; nothing but the manifest is read at construction. The first
    time a process opens a shard it checks the file against the manifest's size and SHA-256
    (:func:`~ontrack.data.cache.shards.verify_shard`: one read of the file, about 0.8 ms per
    MB), so a damaged shard is an error naming it, never other numbers.

    Args:
        path: the cache directory ``<out>/<key>`` (with ``manifest.json``).
        indices: optional subset (global sample indices) this dataset exposes, in order.
        max_open_shards: shards kept mapped per process.

    Raises:
        CacheError: for an incomplete cache or a wrong format version; when a shard is read,
            for a shard whose bytes differ from the manifest's record.
        NoSamplesError: for a cache that holds no sample at all.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        indices: Sequence[int] | None = None,
        max_open_shards: int = 16,
    ) -> None:
        self.path = Path(path)
        self.manifest = read_manifest(self.path)
        self.shard_files = [self.path / s["file"] for s in self.manifest["shards"]]
        counts = [int(s["num_samples"]) for s in self.manifest["shards"]]
        self._starts = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
        total = int(self._starts[-1])
        if total == 0:
            sources = {
                name: SourceCounts.from_dict(entry)
                for name, entry in self.manifest.get("sources", {}).items()
            }
            raise NoSamplesError(
                f"{self.path}: the cache holds no sample ({describe_skips(sources)}); "
                "nothing to score or train on"
            )
        if indices is None:
            self.indices = np.arange(total, dtype=np.int64)
        else:
            self.indices = np.asarray(indices, dtype=np.int64)
            if len(self.indices) and (self.indices.min() < 0 or self.indices.max() >= total):
                raise IndexError(f"indices: expected values in [0, {total})")
        self.max_open_shards = max_open_shards
        self._open: OrderedDict[int, tuple[dict[str, NDArray[Any]], ShardColumns]] = OrderedDict()
        self._verified: set[int] = set()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_open"] = OrderedDict()  # maps are per process
        state["_verified"] = set()  # so is the check of the bytes they map
        return state

    def _verify(self, shard: int) -> None:
        """Check shard ``shard`` against the manifest, once per process."""
        if shard not in self._verified:
            verify_shard(self.shard_files[shard], self.manifest["shards"][shard])
            self._verified.add(shard)

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def num_samples_total(self) -> int:
        """Samples in the whole cache (ignoring ``indices``)."""
        return int(self._starts[-1])

    def _shard(self, shard: int) -> tuple[dict[str, NDArray[Any]], ShardColumns]:
        """Shard ``shard``'s mapped arrays and resolved columns (opened, checked on first use)."""
        opened = self._open.get(shard)
        if opened is None:
            self._verify(shard)
            path = self.shard_files[shard]
            arrays = mmap_npz(path)
            try:
                opened = (arrays, ShardColumns(arrays))
            except (KeyError, ValueError) as exc:
                raise CacheError(f"{path}: {exc}; prepare the cache again") from exc
            self._open[shard] = opened
            while len(self._open) > self.max_open_shards:
                self._open.popitem(last=False)
        else:
            self._open.move_to_end(shard)
        return opened

    def locate(self, index: int) -> tuple[int, int]:
        """(shard, position in shard) of global sample ``index``."""
        shard = int(np.searchsorted(self._starts, index, side="right") - 1)
        return shard, int(index - self._starts[shard])

    def __getitem__(self, i: int) -> AgentSample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        return self.__getitems__([i])[0]

    def __getitems__(self, items: Sequence[int]) -> list[AgentSample]:
        """Several samples at once (what a ``DataLoader`` asks for): each shard's decoded together.

        The same samples as ``[self[i] for i in items]``, with the per-call work of decoding
        paid once per shard and batch.
        """
        located: dict[int, list[tuple[int, int]]] = {}
        for k, i in enumerate(items):
            if not -len(self) <= i < len(self):
                raise IndexError(f"index {i} out of range for {len(self)} samples")
            shard, j = self.locate(int(self.indices[i]))
            located.setdefault(shard, []).append((k, j))
        out: list[AgentSample | None] = [None] * len(items)
        for shard, entries in located.items():
            arrays, columns = self._shard(shard)
            got = samples_from_arrays(arrays, [j for _, j in entries], columns)
            for (k, _), sample in zip(entries, got, strict=True):
                out[k] = sample
        return [s for s in out if s is not None]

    def chunks(self, size: int = 64) -> Iterator[list[AgentSample]]:
        """All samples, in order, ``size`` at a time.

        Each chunk is one :meth:`__getitems__` call: a shard's samples decode together, several
        times faster than one at a time.
        """
        for first in range(0, len(self), size):
            yield self.__getitems__(range(first, min(first + size, len(self))))

    def _column(self, name: str) -> Iterator[str]:
        """One string column of every shard of the whole cache, in order (only that column read)."""
        for shard, f in enumerate(self.shard_files):
            self._verify(shard)
            with np.load(f, allow_pickle=False) as z:
                yield from (str(v) for v in z[name])

    def split_keys(self) -> list[str]:
        """Split key of every sample of the whole cache (reads only that column)."""
        return list(self._column("split_key"))

    def sample_ids(self) -> list[str]:
        """``sample_id`` of every sample of the whole cache, in order (reads only the extras).

        What ``[s.sample_id for s in dataset]`` gives without decoding a sample, so that a caller
        that needs a few samples by id (``ontrack plot``) can :meth:`subset` to them first.
        """
        return [str(decode_extras(e)["sample_id"]) for e in self._column("extras_json")]

    def subset(self, indices: Sequence[int]) -> SampleDataset:
        """A dataset over the given global indices of the same cache.

        Shards this dataset has verified count as verified for the subset (same process).
        """
        out = SampleDataset(self.path, indices, self.max_open_shards)
        out._verified = self._verified
        return out
