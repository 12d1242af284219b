"""Writing a cache: shards prepared in parallel (or by independent jobs), resumable, atomic."""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import torch

from ontrack.data.cache.shards import (
    FORMAT_VERSION,
    CacheError,
    cache_key,
    samples_to_arrays,
    sha256_file,
    write_npz,
)
from ontrack.data.cache.units import iter_unit_samples_in_context, list_units
from ontrack.data.counts import NoSamplesError, SourceCounts, describe_skips
from ontrack.data.formats import SourceFormat
from ontrack.data.readers.registry import (
    ReaderOptions,
    Unit,
)
from ontrack.data.samples import AgentSample, SampleConfig, SceneContext
from ontrack.io import OutputBusyError, OutputLock, atomic_write_json
from ontrack.progress import ProgressBar, progress_bar


@dataclass(frozen=True)
class _ShardJob:
    directory: str
    shard: int
    units: tuple[Unit, ...]
    config: SampleConfig
    options: ReaderOptions
    map_root: str | None


def _shard_name(k: int) -> str:
    return f"shard-{k:05d}"


def _run_shard(job: _ShardJob) -> dict[str, Any]:
    """Read the shard's units, extract samples, write the shard, return its record.

    Runs on one torch thread (the workers run side by side); in the calling process the
    caller's thread count is restored afterwards, so that its own work does not change.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _write_shard(job)
    finally:
        torch.set_num_threads(threads)


def _write_shard(job: _ShardJob) -> dict[str, Any]:
    t0 = time.perf_counter()
    directory = Path(job.directory)
    per_source: dict[str, SourceCounts] = {}
    samples: list[AgentSample] = []
    contexts: list[SceneContext | None] = []
    for unit, got, ctx, counts in iter_unit_samples_in_context(
        job.units, job.config, job.options, job.map_root
    ):
        per_source.setdefault(unit.source, SourceCounts()).add(counts)
        samples.extend(got)
        contexts.extend(ctx)
    arrays = samples_to_arrays(samples, job.config, contexts)
    npz = directory / f"{_shard_name(job.shard)}.npz"
    write_npz(npz, arrays)
    record = {
        "shard": job.shard,
        "file": npz.name,
        "num_samples": len(samples),
        "size": npz.stat().st_size,
        "sha256": sha256_file(npz),
        "units": [u.path for u in job.units],
        "sources": {k: v.to_dict() for k, v in sorted(per_source.items())},
        "seconds": round(time.perf_counter() - t0, 3),
    }
    atomic_write_json(directory / f"{_shard_name(job.shard)}.json", record)
    return record


def _complete_record(directory: Path, shard: int) -> dict[str, Any] | None:
    meta = directory / f"{_shard_name(shard)}.json"
    npz = directory / f"{_shard_name(shard)}.npz"
    if not (meta.is_file() and npz.is_file()):
        return None
    try:
        record: dict[str, Any] = json.loads(meta.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if record.get("size") != npz.stat().st_size or record.get("sha256") != sha256_file(npz):
        return None
    return record


@dataclass(frozen=True)
class PrepareResult:
    """What :func:`prepare_cache` did.

    Attributes:
        path: the cache directory ``<out>/<key>``.
        key: the cache key.
        complete: True when the manifest exists (every shard done).
        shards_written: shards this call wrote.
        shards_reused: shards of this job that were already complete.
        samples_written: samples in the shards this call wrote.
        seconds: wall time of this call.
        manifest: the manifest when complete, else None.
    """

    path: Path
    key: str
    complete: bool
    shards_written: int
    shards_reused: int
    samples_written: int
    seconds: float
    manifest: dict[str, Any] | None


def _progress(total: int, enabled: bool) -> ProgressBar:
    return progress_bar("shards", total, unit="shard", show=None if enabled else False)


def prepare_cache(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: SampleConfig | None = None,
    *,
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
    workers: int = 0,
    shard_index: int = 0,
    num_shards: int = 1,
    units_per_shard: int = 32,
    progress: bool = False,
    wait: bool = False,
) -> PrepareResult:
    """Preprocess a source into a sample cache (resuming any earlier partial run).

    Args:
        source: a path or ``"synthetic:N[:SEED]"`` (see :func:`list_units`).
        out: the cache root; the cache goes to ``out/<key>``.
        config: sample settings.
        format: force a source format.
        options: reader options.
        workers: worker processes (0 = in this process).
        shard_index: this job's index in ``[0, num_shards)``.
        num_shards: number of independent jobs preparing the same cache.
        units_per_shard: units per shard file.
        progress: show a progress bar.
        wait: when another process is preparing the same job, wait for it and then reuse
            its shards (what trainings started together on one cache want) instead of
            failing with :class:`~ontrack.io.OutputBusyError`.

    Returns:
        A :class:`PrepareResult`.

    Raises:
        ValueError: for bad shard arguments.
        CacheError: if the cache directory holds a different key's config.
        NoSamplesError: when the source holds no unit (before anything is written) or its
            complete cache holds no sample (the manifest is written, and loading it fails
            the same way).
    """
    t0 = time.perf_counter()
    cfg = config or SampleConfig()
    opts = options or ReaderOptions()
    if num_shards < 1 or not 0 <= shard_index < num_shards:
        raise ValueError(
            f"shard_index/num_shards: expected 0 <= {shard_index} < {num_shards} and >= 1"
        )
    if units_per_shard < 1:
        raise ValueError(f"units_per_shard: expected >= 1, got {units_per_shard}")
    units, listing_skips, map_root = list_units(source, format, opts)
    key, inputs = cache_key(units, cfg, opts, map_root, units_per_shard)
    directory = Path(out) / key
    _claim_key(directory, key, {"key": key, "inputs": inputs, "source": str(source)})
    chunks = [tuple(units[i : i + units_per_shard]) for i in range(0, len(units), units_per_shard)]
    # One process per job: the same job started twice would write the same shards.
    job_lock = OutputLock.acquire(
        directory / f".prepare-{shard_index}-of-{num_shards}.lock",
        f"cache {directory} (job {shard_index} of {num_shards})",
        wait=wait,
    )
    try:
        return _prepare_job(
            directory,
            key,
            chunks,
            shard_index,
            num_shards,
            listing_skips,
            cfg,
            opts,
            map_root,
            progress,
            workers,
            t0,
        )
    finally:
        job_lock.release(remove=True)


def _claim_key(directory: Path, key: str, config: dict[str, Any]) -> None:
    """Create ``directory`` with its ``config.json``, or check that the one there is ``key``'s."""
    directory.mkdir(parents=True, exist_ok=True)
    config_path = directory / "config.json"
    if config_path.is_file():
        old = json.loads(config_path.read_text())
        if old.get("key") != key:
            raise CacheError(f"{config_path}: belongs to key {old.get('key')!r}, not {key!r}")
    else:
        atomic_write_json(config_path, config)


def _prepare_job(
    directory: Path,
    key: str,
    chunks: list[tuple[Unit, ...]],
    shard_index: int,
    num_shards: int,
    listing_skips: list[tuple[str, str, str]],
    cfg: SampleConfig,
    opts: ReaderOptions,
    map_root: str | None,
    progress: bool,
    workers: int,
    t0: float,
) -> PrepareResult:
    """Write this job's missing shards (its claim is held), then the manifest if all are done."""
    mine = [k for k in range(len(chunks)) if k % num_shards == shard_index]
    # leftovers of killed runs of this job's shards
    for k in mine:
        for leftover in directory.glob(f".{_shard_name(k)}.*.tmp-*"):
            leftover.unlink(missing_ok=True)
    todo = [k for k in mine if _complete_record(directory, k) is None]
    reused = len(mine) - len(todo)
    jobs = [_ShardJob(str(directory), k, chunks[k], cfg, opts, map_root) for k in todo]
    written = 0
    samples = 0
    bar = _progress(len(mine), progress)
    bar.advance(reused)
    try:
        if workers <= 0 or len(jobs) <= 1:
            for job in jobs:
                rec = _run_shard(job)
                written += 1
                samples += int(rec["num_samples"])
                bar.advance()
        else:
            # forkserver/spawn, never fork: the parent may hold torch/OpenMP threads
            if os.name == "posix":
                ctx: Any = get_context("forkserver")
                ctx.set_forkserver_preload(["ontrack.data.cache"])
            else:  # pragma: no cover - not exercised on Linux CI
                ctx = get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
                futures = [pool.submit(_run_shard, job) for job in jobs]
                for fut in as_completed(futures):
                    rec = fut.result()
                    written += 1
                    samples += int(rec["num_samples"])
                    bar.advance()
    finally:
        bar.close()
    manifest = _maybe_write_manifest(directory, key, len(chunks), listing_skips, cfg)
    if manifest is not None and int(manifest["num_samples"]) == 0:
        sources = {k: SourceCounts.from_dict(v) for k, v in manifest["sources"].items()}
        raise NoSamplesError(
            f"{directory}: the source gave no samples ({describe_skips(sources)}); "
            "nothing to train on or score"
        )
    return PrepareResult(
        path=directory,
        key=key,
        complete=manifest is not None,
        shards_written=written,
        shards_reused=reused,
        samples_written=samples,
        seconds=time.perf_counter() - t0,
        manifest=manifest,
    )


def _maybe_write_manifest(
    directory: Path,
    key: str,
    num_chunks: int,
    listing_skips: list[tuple[str, str, str]],
    config: SampleConfig,
) -> dict[str, Any] | None:
    records = []
    for k in range(num_chunks):
        rec = _complete_record(directory, k)
        if rec is None:
            return None
        records.append(rec)
    totals: dict[str, SourceCounts] = {}
    for rec in records:
        for name, d in rec["sources"].items():
            totals.setdefault(name, SourceCounts()).add(SourceCounts.from_dict(d))
    for name, reason, path in listing_skips:
        counts = totals.setdefault(name, SourceCounts())
        counts.skipped[f"read: {reason}"] += 1
        counts.skipped_files.append([path, reason])
    skipped: Counter[str] = Counter()
    for c in totals.values():
        skipped.update(c.skipped)
    manifest = {
        "key": key,
        "format_version": FORMAT_VERSION,
        "sample_config": config.to_dict(),
        "num_samples": sum(int(r["num_samples"]) for r in records),
        "shards": [
            {
                "file": r["file"],
                "num_samples": r["num_samples"],
                "size": r["size"],
                "sha256": r["sha256"],
            }
            for r in records
        ],
        "sources": {k: v.to_dict() for k, v in sorted(totals.items())},
        "skipped": dict(sorted(skipped.items())),
        "listing_skipped": [list(s) for s in listing_skips],
    }
    try:
        lock = OutputLock.acquire(directory / ".manifest.lock", f"{directory / 'manifest.json'}")
    except OutputBusyError:
        return manifest  # another job is writing this very manifest
    try:
        atomic_write_json(directory / "manifest.json", manifest)
    finally:
        lock.release(remove=True)
    return manifest
