"""Samples of any source, in one call: raw datasets, prepared caches and synthetic scenes.

:func:`load_samples` is what every command that works on a whole source uses (``data inspect``,
``data export``, ``evaluate``, ``plot``), so that they all select exactly the same samples and
count every skipped candidate the same way as ``data prepare``. It is also where sources are
refused as a whole, for every command alike: a cache directory without its manifest (an
interrupted ``data prepare``) or a cache root is an error naming the directory, and a source
that gives no sample at all is a :class:`~ontrack.data.counts.NoSamplesError` saying what was
skipped, never "0 of 0 samples". A whole raw source is read once: the next command that reads
the same files with the same settings loads its samples from the read cache
(:mod:`~ontrack.data.cache.read_cache`).
"""

from __future__ import annotations

import os
import sys
from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ontrack.data.cache import (
    CacheError,
    ReaderOptions,
    SampleDataset,
    SourceFormat,
    Unit,
    is_synthetic_spec,
    iter_unit_samples,
    list_units,
    read_manifest,
)
from ontrack.data.cache.read_cache import (
    counts_in_read_order,
    plan_read_cache,
    read_cache_dir,
    read_through_cache,
)
from ontrack.data.cache.shards import MANIFEST_FILE
from ontrack.data.counts import NoSamplesError, SourceCounts, describe_skips
from ontrack.data.samples import AgentSample, SampleConfig

__all__ = [
    "LoadedSamples",
    "NoSamplesError",
    "UnreadableFileError",
    "check_not_partial_cache",
    "is_cache_dir",
    "load_samples",
]


class UnreadableFileError(ValueError):
    """``strict`` loading: a file of the source could not be read (the message says which, why)."""


def file_message(path: str, message: str) -> str:
    """``"<path>: <message>"``, without repeating a path the message already starts with."""
    return message if message.startswith(path) else f"{path}: {message}"


@dataclass
class LoadedSamples:
    """The samples of a source with the counts of everything that did not become one.

    Attributes:
        samples: the samples, in the source's stable order.
        counts: per source name (``"<format>:<path>"``): scenes, windows, skipped reasons.
        listing_skipped: ``[source, reason, path]`` of every file that could not be read as a
            unit (unrecognised, missing, not in a dataset index).
        config: the sample settings the samples were cut with (a cache's own settings).
    """

    samples: list[AgentSample]
    counts: dict[str, SourceCounts] = field(default_factory=dict)
    listing_skipped: list[list[str]] = field(default_factory=list)
    config: SampleConfig = field(default_factory=SampleConfig)

    @property
    def skipped(self) -> Counter[str]:
        """Reason -> candidates (or files) skipped, over all sources."""
        total: Counter[str] = Counter()
        for c in self.counts.values():
            total.update(c.skipped)
        return total

    @property
    def windows(self) -> int:
        """Samples cut from what was read (every source; before any ``sample_ids`` choice)."""
        return sum(c.windows for c in self.counts.values())

    @property
    def map_undefined(self) -> Counter[str]:
        """Reason -> samples kept without map metrics (``"no_map_coverage"``), over all sources."""
        total: Counter[str] = Counter()
        for c in self.counts.values():
            total.update(c.map_undefined)
        return total

    @property
    def skipped_files(self) -> list[list[str]]:
        """``[path, reason]`` of every file that was not read, over all sources."""
        return [item for c in self.counts.values() for item in c.skipped_files]


def is_cache_dir(source: str | os.PathLike[str]) -> bool:
    """True for a prepared cache directory (one with a ``manifest.json``)."""
    path = Path(source)
    return path.is_dir() and (path / MANIFEST_FILE).is_file()


def check_not_partial_cache(source: str | os.PathLike[str]) -> None:
    """Refuse a directory that is a cache without its manifest, or the root of caches.

    A cache directory is recognised by what ``data prepare`` writes into it before the manifest
    (``config.json``, ``shard-*.npz`` / ``shard-*.json``); read as a raw source it would give
    no sample and no error.

    Raises:
        CacheError: naming the directory: incomplete (run ``data prepare`` again), or a cache
            root (pass one of the caches below it).
    """
    path = Path(source)
    if not path.is_dir() or is_cache_dir(path):
        return
    if (path / "config.json").is_file() or any(path.glob("shard-*.npz")):
        read_manifest(path)  # raises its "incomplete" message, naming the directory
    caches = sorted(str(p) for p in path.iterdir() if is_cache_dir(p))
    if caches:
        raise CacheError(
            f"{path}: a cache root, not a cache; pass one of its caches ({', '.join(caches[:3])})"
        )


def load_samples(
    source: str | os.PathLike[str],
    config: SampleConfig | None = None,
    *,
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
    limit: int | None = None,
    strict: bool = False,
    progress: bool | None = None,
    read_cache: str | os.PathLike[str] | bool | None = None,
    sample_ids: Collection[str] | None = None,
) -> LoadedSamples:
    """Read a source and cut its samples.

    A whole raw path source goes through the read cache
    (:mod:`~ontrack.data.cache.read_cache`): the first read keeps the samples on disk, later
    reads of the same files with the same settings load them from there, with the same
    samples, counts and ``listing_skipped`` as reading the files again. Reads with a ``limit``
    and synthetic sources (cheap to make) never use it.

    Args:
        source: a raw source (a path the readers accept, or ``"synthetic:N[:SEED]"``) or a
            prepared cache directory (recognised by its ``manifest.json``; its own settings are
            used and ``config`` must be None or equal to them).
        config: sample settings for raw sources; the defaults when None.
        format: force a raw source's format.
        options: reader options for raw sources.
        limit: stop after this many samples (the first ones in the source's order); counts
            then cover only the units read.
        strict: raise on the first file that cannot be read instead of counting it.
        progress: a progress bar over the units of a raw source on standard error (reading a
            whole dataset takes minutes), and one line saying whether the read cache had the
            source; None shows them when standard error is a terminal.
        read_cache: the read-cache directory, False to read without it, None for the
            environment's choice (see :func:`~ontrack.data.cache.read_cache_dir`).
        sample_ids: only the samples with these ids, in the source's order, after ``limit``
            (an empty selection is no error); a cache or read-cache entry decodes only those.
            The counts stay the whole source's.

    Raises:
        FileNotFoundError: if a path source does not exist.
        ValueError: for a malformed source specification, or a ``config`` that differs from a
            cache's own settings.
        CacheError: for an incomplete cache (a directory ``data prepare`` wrote into but did
            not finish), a cache root, or a shard that differs from the manifest.
        NoSamplesError: when the source gives no sample (naming it and what was skipped).
        UnreadableFileError: with ``strict``, naming the first unreadable file and why.
    """
    if limit is not None and limit < 1:
        raise ValueError(f"limit: expected a positive number of samples, got {limit}")
    check_not_partial_cache(source)
    wanted = None if sample_ids is None else frozenset(sample_ids)
    if is_cache_dir(source):
        return _load_prepared(source, config, limit, wanted)
    cfg = config or SampleConfig()
    units, skips, map_root = list_units(source, format, options)
    if strict and skips and skips[0][1] != "unrecognised file":
        raise UnreadableFileError(file_message(skips[0][2], skips[0][1]))
    show = sys.stderr.isatty() if progress is None else progress
    synthetic = format == "synthetic" or (format == "auto" and is_synthetic_spec(source))
    directory = None if limit is not None or synthetic else read_cache_dir(read_cache)
    loaded = None
    if directory is not None:
        plan = plan_read_cache(directory, source, format, units, skips, map_root, cfg, options)
        loaded = read_through_cache(
            plan,
            lambda entry: _load_entry(entry, source, units, skips, cfg, show, wanted),
            progress=show,
        )
        # A strict read stops at the first unreadable unit: reading again finds it, as today.
        if loaded is not None and strict and len(loaded.skipped_files) > len(skips):
            loaded = None
    if loaded is None:
        loaded = _read_units(source, units, skips, map_root, cfg, options, limit, strict, show)
        loaded.samples = [s for s in loaded.samples if wanted is None or s.sample_id in wanted]
    if not loaded.samples and (wanted is None or not loaded.windows):
        raise NoSamplesError(f"{source}: no samples ({describe_skips(loaded.counts)})")
    return loaded


def _load_prepared(
    source: str | os.PathLike[str],
    config: SampleConfig | None,
    limit: int | None,
    wanted: frozenset[str] | None,
) -> LoadedSamples:
    """The samples of a prepared cache directory, with its manifest's counts."""
    manifest = read_manifest(source)
    cached = SampleConfig(**manifest["sample_config"])
    if config is not None and config != cached:
        raise ValueError(
            f"{source}: the cache was prepared with other sample settings than requested "
            f"({cached} != {config})"
        )
    dataset = _selected(SampleDataset(source), wanted, limit)
    return LoadedSamples(
        samples=[sample for chunk in dataset.chunks() for sample in chunk],
        counts={name: SourceCounts.from_dict(entry) for name, entry in manifest["sources"].items()},
        listing_skipped=[list(s) for s in manifest.get("listing_skipped", [])],
        config=cached,
    )


def _load_entry(
    entry: Path,
    source: str | os.PathLike[str],
    units: Sequence[Unit],
    skips: Sequence[tuple[str, str, str]],
    config: SampleConfig,
    show: bool,
    wanted: frozenset[str] | None,
) -> LoadedSamples:
    """A read-cache entry as reading its raw source gives it (same counts, in the same order).

    An entry whose manifest holds no sample gives no sample (the caller reports the skips).

    Raises:
        CacheError: for a damaged entry (the read cache then writes it again).
    """
    from ontrack.progress import progress_bar

    manifest = read_manifest(entry)
    samples: list[AgentSample] = []
    if int(manifest["num_samples"]) > 0:
        dataset = _selected(SampleDataset(entry), wanted, None)
        desc = f"loading {source} from the read cache"
        with progress_bar(desc, len(dataset), unit="sample", show=show) as bar:
            for chunk in dataset.chunks():
                samples.extend(chunk)
                bar.advance(len(chunk))
    return LoadedSamples(
        samples=samples,
        counts=counts_in_read_order(manifest, units, skips),
        listing_skipped=[list(s) for s in manifest.get("listing_skipped", [])],
        config=config,
    )


def _selected(
    dataset: SampleDataset, wanted: frozenset[str] | None, limit: int | None
) -> SampleDataset:
    """The first ``limit`` samples of ``dataset`` (all for None), those ``wanted`` among them."""
    first = range(len(dataset) if limit is None else min(limit, len(dataset)))
    if wanted is None:
        return dataset if limit is None else dataset.subset(first)
    ids = dataset.sample_ids()
    return dataset.subset([i for i in first if ids[i] in wanted])


def _read_units(
    source: str | os.PathLike[str],
    units: Sequence[Unit],
    skips: Sequence[tuple[str, str, str]],
    map_root: str | None,
    config: SampleConfig,
    options: ReaderOptions | None,
    limit: int | None,
    strict: bool,
    show: bool,
) -> LoadedSamples:
    """Read the units of a raw source one by one (with a progress bar when ``show``)."""
    from ontrack.progress import progress_bar

    loaded = LoadedSamples(samples=[], listing_skipped=[list(s) for s in skips], config=config)
    for name, reason, path in skips:
        counts = loaded.counts.setdefault(name, SourceCounts())
        counts.skipped[f"read: {reason}"] += 1
        counts.skipped_files.append([path, reason])
    bar = progress_bar(f"reading {source}", len(units), unit="file", show=show)
    try:
        for unit, got, counts in iter_unit_samples(units, config, options, map_root):
            bar.advance(note=f"{len(loaded.samples) + len(got)} samples")
            if strict and counts.skipped_files:
                raise UnreadableFileError(file_message(*counts.skipped_files[0]))
            loaded.counts.setdefault(unit.source, SourceCounts()).add(counts)
            loaded.samples.extend(got)
            if limit is not None and len(loaded.samples) >= limit:
                del loaded.samples[limit:]
                break
    finally:
        bar.close()
    return loaded
