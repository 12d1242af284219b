"""The automatic read cache: a raw source read once is loaded from disk by the next command.

``evaluate``, ``plot``, ``data export`` and ``data inspect`` read a whole raw source through
:func:`~ontrack.data.sources.load_samples`, which keeps what it read in an *entry* of the read
cache: a complete prepared cache (:func:`~ontrack.data.cache.prepare_cache`, loaded with
:class:`~ontrack.data.cache.SampleDataset`), so the read cache has no format of its own.

Layout of the read-cache directory (:func:`read_cache_dir`)::

    <key>/                  one entry: a prepared cache, published whole (renamed into place)
        read-cache.json     ENTRY_FILE: what the entry is (source, keys, samples), for
                            ``data cache-list`` and for telling entries from anything else
        manifest.json, shard-*.npz, ...
    .<key>.lock             held while one process writes (or repairs) that entry
    .staging-<key>-<pid>/   where that process prepares it (removed when it is done)
    .trash-<name>-<pid>/    a damaged entry or stale staging directory being removed

The key digests the prepared cache's key (sample settings, reader options, every unit's files
with their sizes and modification times, the nuScenes map files, the shard format version) and
the files the listing skipped, so a changed setting, a touched or added file never reuses a
stale entry. An entry is written in a staging directory claimed with
:func:`~ontrack.io.claim_output_dir` and renamed into place once complete, under an
:class:`~ontrack.io.OutputLock` on its key: of two processes reading the same new source, one
writes the entry and the other reads the source itself without waiting. An entry that cannot be
loaded (a damaged shard, a missing manifest) is never trusted: it is removed, with a message,
and written again.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ontrack.data.cache.prepare import prepare_cache
from ontrack.data.cache.shards import CacheError, cache_key, read_manifest
from ontrack.data.counts import NoSamplesError, SourceCounts
from ontrack.data.formats import SourceFormat
from ontrack.data.readers.registry import ReaderOptions, Unit
from ontrack.data.samples import SampleConfig
from ontrack.io import (
    OutputBusyError,
    OutputLock,
    atomic_write_json,
    claim_output_dir,
    lock_state,
)

__all__ = [
    "ENTRY_FILE",
    "NO_READ_CACHE_ENV",
    "READ_CACHE_ENV",
    "ReadCacheEntry",
    "ReadCachePlan",
    "clear_read_cache",
    "counts_in_read_order",
    "default_read_cache_dir",
    "list_read_cache",
    "plan_read_cache",
    "read_cache_dir",
    "read_through_cache",
]

#: The read-cache directory (default: :func:`default_read_cache_dir`).
READ_CACHE_ENV = "ONTRACK_CACHE_DIR"
#: Set to ``1`` (``true``, ``yes``) to read raw sources without the read cache.
NO_READ_CACHE_ENV = "ONTRACK_NO_READ_CACHE"
#: The file that marks a directory of the read cache as one of its entries.
ENTRY_FILE = "read-cache.json"
#: Bumped when the entry layout (not the shards: their version is in the prepared key) changes.
_ENTRY_VERSION = 1
#: Shards per entry aimed at: the progress bar of a first read moves in about this many steps.
_SHARDS_PER_ENTRY = 64

T = TypeVar("T")


def default_read_cache_dir() -> Path:
    """The platform's user cache directory for ontrack's read cache.

    ``$XDG_CACHE_HOME/ontrack/read`` (``~/.cache/ontrack/read`` when unset) on Linux and other
    Unixes, ``~/Library/Caches/ontrack/read`` on macOS, ``%LOCALAPPDATA%/ontrack/Cache/read``
    on Windows.
    """
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "ontrack" / "read"
    if os.name == "nt":  # pragma: no cover - not exercised on Linux CI
        base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
        return Path(base) / "ontrack" / "Cache" / "read"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base_dir = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base_dir / "ontrack" / "read"


def _env_disabled() -> bool:
    return os.environ.get(NO_READ_CACHE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def read_cache_dir(setting: str | os.PathLike[str] | bool | None = None) -> Path | None:
    """Where the read cache is, or None when it is off.

    Args:
        setting: a directory; False (off); True or None: ``$ONTRACK_CACHE_DIR``, else
            :func:`default_read_cache_dir`. None (the default of every caller) is off when
            ``$ONTRACK_NO_READ_CACHE`` is set, True ignores that variable.

    Returns:
        The directory (absolute; not created here), or None.
    """
    if setting is False or (setting is None and _env_disabled()):
        return None
    if setting is None or setting is True:
        value = os.environ.get(READ_CACHE_ENV, "").strip()
        return Path(value).expanduser().absolute() if value else default_read_cache_dir()
    return Path(setting).expanduser().absolute()


@dataclass(frozen=True)
class ReadCachePlan:
    """Where the samples of one raw source (with its settings) are kept in the read cache.

    Attributes:
        directory: the read-cache directory.
        key: the entry's key (see the module docstring).
        prepared_key: the key :func:`~ontrack.data.cache.prepare_cache` gives the same source.
        units_per_shard: the shard size the entry is prepared with.
        listing_skipped: ``(source, reason, path)`` of the files the listing skipped.
        source: the raw source, as given to :func:`~ontrack.data.cache.prepare_cache`.
        config: the sample settings.
        format: the source format.
        options: the reader options.
    """

    directory: Path
    key: str
    prepared_key: str
    units_per_shard: int
    listing_skipped: tuple[tuple[str, str, str], ...]
    source: str | os.PathLike[str]
    config: SampleConfig
    format: SourceFormat
    options: ReaderOptions | None

    @property
    def entry(self) -> Path:
        """The entry's directory."""
        return self.directory / self.key


def plan_read_cache(
    directory: Path,
    source: str | os.PathLike[str],
    format: SourceFormat,
    units: Sequence[Unit],
    listing_skips: Sequence[tuple[str, str, str]],
    map_root: str | None,
    config: SampleConfig,
    options: ReaderOptions | None,
) -> ReadCachePlan:
    """The entry of a raw source, from its listing (:func:`~ontrack.data.cache.list_units`).

    Costs one ``stat`` per file of the source (the prepared key records sizes and times).
    """
    units_per_shard = max(1, -(-len(units) // _SHARDS_PER_ENTRY))
    prepared_key, _ = cache_key(units, config, options, map_root, units_per_shard)
    text = json.dumps(
        {
            "entry_version": _ENTRY_VERSION,
            "prepared_key": prepared_key,
            "listing_skipped": [list(s) for s in listing_skips],
        },
        sort_keys=True,
    )
    key = hashlib.sha256(text.encode()).hexdigest()[:20]
    skipped = tuple((str(a), str(b), str(c)) for a, b, c in listing_skips)
    return ReadCachePlan(
        directory, key, prepared_key, units_per_shard, skipped, source, config, format, options
    )


def counts_in_read_order(
    manifest: dict[str, Any],
    units: Sequence[Unit],
    listing_skips: Sequence[tuple[str, str, str]],
) -> dict[str, SourceCounts]:
    """A cache's per-source counts, ordered as reading the raw source orders them.

    A raw read counts the listing's skipped files first (in listing order), then the units (in
    their order); a manifest keeps the sources sorted by name and may keep the listing's files
    in another place of each source's ``skipped_files``. The numbers are the same either way:
    this puts the sources and each source's listing files back in the raw read's order, so that
    both give equal :class:`~ontrack.data.sources.LoadedSamples` and identical outputs.
    """
    cached = {name: SourceCounts.from_dict(entry) for name, entry in manifest["sources"].items()}
    order = [name for name, _, _ in listing_skips] + [u.source for u in units]
    names = list(dict.fromkeys(n for n in order if n in cached))
    names += [n for n in cached if n not in names]
    for name in names:
        first = [[path, reason] for src, reason, path in listing_skips if src == name]
        rest = list(cached[name].skipped_files)
        for item in first:
            if item in rest:
                rest.remove(item)
        cached[name].skipped_files = first + rest
    return {name: cached[name] for name in names}


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _remove_tree(path: Path) -> None:
    """Remove a directory: renamed away first, so no reader finds it half removed."""
    if not path.exists():
        return
    trash = path.with_name(f".trash-{path.name}-{os.getpid()}")
    try:
        os.replace(path, trash)
    except OSError:
        trash = path
    shutil.rmtree(trash, ignore_errors=True)


def _check_entry(plan: ReadCachePlan) -> None:
    """Raise :class:`CacheError` unless the entry is one this plan wrote, complete."""
    marker = plan.entry / ENTRY_FILE
    try:
        record = json.loads(marker.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CacheError(f"{marker}: not readable ({exc})") from exc
    manifest = read_manifest(plan.entry)
    if record.get("key") != plan.key or manifest.get("key") != plan.prepared_key:
        raise CacheError(f"{plan.entry}: holds another source's samples (key differs)")


def read_through_cache(
    plan: ReadCachePlan, load: Callable[[Path], T], *, progress: bool
) -> T | None:
    """Load a raw source from its read-cache entry, writing the entry first when it is missing.

    Args:
        plan: the source's entry (:func:`plan_read_cache`).
        load: makes the result from a complete prepared cache directory; raises
            :class:`CacheError` when the directory turns out damaged. It is also given a cache
            whose manifest holds no sample (so the caller can report the skips).
        progress: show the reading's progress bar and say on standard error whether the
            entry was found ("read cache: hit DIR") or is being written.

    Returns:
        ``load``'s result, or None when the caller should read the source itself: another
        process is writing this entry, the entry could not be written (the message says why),
        or the source changed while it was read.
    """
    entry = plan.entry
    damaged = None
    if entry.is_dir():
        try:
            _check_entry(plan)
            if progress:
                _say(f"read cache: hit {entry}")
            return load(entry)
        except CacheError as exc:
            damaged = exc
    try:
        plan.directory.mkdir(parents=True, exist_ok=True)
        lock = OutputLock.acquire(plan.directory / f".{plan.key}.lock", f"read cache {entry}")
    except OutputBusyError:
        if progress or damaged is not None:
            _say(f"read cache: {entry} is being written by another process; reading {plan.source}")
        return None
    except OSError as exc:
        _say(f"read cache: cannot write in {plan.directory} ({exc}); reading {plan.source}")
        return None
    try:
        if damaged is not None:
            _say(f"read cache: {entry} cannot be used ({damaged}); writing it again")
        return _write_and_load(plan, load, progress)
    finally:
        lock.release(remove=True)


def _write_and_load(plan: ReadCachePlan, load: Callable[[Path], T], progress: bool) -> T | None:
    """With the entry's lock held: prepare the entry in a staging directory, publish, load."""
    entry = plan.entry
    source = plan.source
    if entry.is_dir():
        try:  # written by another process between our look and our lock
            _check_entry(plan)
            return load(entry)
        except CacheError:
            _remove_tree(entry)
    for stale in plan.directory.glob(f".staging-{plan.key}-*"):
        _remove_tree(stale)  # its writer was killed: we hold the key's lock
    if progress:
        _say(f"writing read cache {entry} (reading {source})")
    staging = plan.directory / f".staging-{plan.key}-{os.getpid()}"
    prepared = staging / plan.prepared_key
    try:
        with claim_output_dir(staging, what=f"read cache {entry}"):
            try:
                result = prepare_cache(
                    source,
                    staging,
                    plan.config,
                    format=plan.format,
                    options=plan.options,
                    units_per_shard=plan.units_per_shard,
                    progress=progress,
                )
            except NoSamplesError:
                # Its manifest is written: the caller reports the skips as a raw read does.
                # Nothing to keep (an entry without samples would fail every later load).
                return load(prepared) if (prepared / "manifest.json").is_file() else None
            manifest = result.manifest
            if (
                manifest is None
                or result.key != plan.prepared_key
                or manifest.get("listing_skipped") != [list(s) for s in plan.listing_skipped]
            ):
                _say(f"read cache: {source} changed while it was read; not kept")
                return load(prepared) if manifest is not None else None
            atomic_write_json(
                prepared / ENTRY_FILE,
                {
                    "key": plan.key,
                    "prepared_key": plan.prepared_key,
                    "entry_version": _ENTRY_VERSION,
                    "source": str(source),
                    "num_samples": int(manifest["num_samples"]),
                    "created": time.strftime("%Y-%m-%d %H:%M:%S"),
                },
            )
            try:
                os.replace(prepared, entry)
            except OSError as exc:
                _say(f"read cache: cannot publish {entry} ({exc}); not kept")
                return load(prepared)
    except OSError as exc:
        _say(f"read cache: cannot write {entry} ({exc}); reading {plan.source}")
        return None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return load(entry)


@dataclass(frozen=True)
class ReadCacheEntry:
    """One entry of the read cache, as ``data cache-list`` shows it.

    Attributes:
        path: the entry directory.
        source: the raw source it holds the samples of.
        num_samples: its samples.
        size: bytes on disk.
        created: when it was written (local time, ``YYYY-MM-DD HH:MM:SS``).
    """

    path: Path
    source: str
    num_samples: int
    size: int
    created: str


def _tree_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink())


def _entries(directory: Path) -> Iterator[ReadCacheEntry]:
    for path in sorted(directory.iterdir()) if directory.is_dir() else []:
        marker = path / ENTRY_FILE
        if path.name.startswith(".") or not path.is_dir() or not marker.is_file():
            continue
        try:
            record = json.loads(marker.read_text())
        except (OSError, json.JSONDecodeError):
            record = {}
        yield ReadCacheEntry(
            path=path,
            source=str(record.get("source", "?")),
            num_samples=int(record.get("num_samples", 0)),
            size=_tree_size(path),
            created=str(record.get("created", "?")),
        )


def list_read_cache(directory: str | os.PathLike[str]) -> list[ReadCacheEntry]:
    """The entries of a read-cache directory (only directories holding :data:`ENTRY_FILE`)."""
    return list(_entries(Path(directory)))


def clear_read_cache(directory: str | os.PathLike[str]) -> list[ReadCacheEntry]:
    """Remove the read cache's entries, and what killed writers left (stale staging, locks).

    Only the read cache's own items are touched: directories holding :data:`ENTRY_FILE`, and
    ``.staging-*`` directories and ``.<key>.lock`` files whose writer no longer runs. Anything
    else in the directory (a prepared cache, results) stays, and so does an entry that a live
    process is writing.

    Returns:
        The entries removed.
    """
    root = Path(directory)
    removed = []
    for entry in _entries(root):
        if lock_state(root / f".{entry.path.name}.lock") == "held":
            continue
        _remove_tree(entry.path)
        removed.append(entry)
    for stale in root.glob(".staging-*") if root.is_dir() else []:
        key = stale.name.removeprefix(".staging-").rsplit("-", 1)[0]
        if stale.is_dir() and lock_state(root / f".{key}.lock") != "held":
            _remove_tree(stale)
    for trash in root.glob(".trash-*") if root.is_dir() else []:
        shutil.rmtree(trash, ignore_errors=True)  # left by a removal that was killed
    for lock in root.glob(".*.lock") if root.is_dir() else []:
        if lock.is_file() and lock_state(lock) == "stale":
            lock.unlink(missing_ok=True)
    return removed
