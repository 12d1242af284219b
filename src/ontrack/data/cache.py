"""A cache of preprocessed agent-centric samples, prepared in parallel and loaded lazily.

Layout of a cache (``<out>/<key>/``)::

    config.json           what the key was computed from (written first, for people)
    shard-00000.npz       samples of the units of shard 0 (uncompressed, memory-mappable)
    shard-00000.json      that shard's counts; its presence marks the shard complete
    ...
    manifest.json         written last, once every shard is complete

The key is a digest of the :class:`~ontrack.data.samples.SampleConfig`, the
:class:`ReaderOptions`, the list of source files with their sizes and modification times, the
shard size and :data:`FORMAT_VERSION`, so a changed setting or a touched file never reuses a stale
cache. Sources are split into *units* (one scenario pickle, one Argoverse 2 scenario or log
directory, one synthetic scene); consecutive units form a shard. ``shard_index`` / ``num_shards``
let independent jobs prepare the shards ``k`` with ``k % num_shards == shard_index`` into the same
directory; whichever job finds every shard complete writes the manifest.

Every file is written to a temporary name and moved into place with :func:`os.replace`, the shard
``.npz`` before its ``.json``: a killed run leaves no half-written shard, and a rerun keeps the
complete shards (checked against the size and SHA-256 their ``.json`` records) and redoes the rest.
Shards are written byte-for-byte deterministically (fixed zip timestamps, sorted members), so a
resumed run produces exactly the files of an uninterrupted one.

Shards hold only plain numpy arrays (no pickled objects): the fixed-size fields stacked over the
shard's samples, the ragged ones (drivable-area edges, centrelines) concatenated with offsets,
strings as unicode arrays, and the per-sample ``extras`` as JSON (arrays tagged and restored).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import zipfile
from collections import Counter, OrderedDict
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, is_dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ontrack.data import schema
from ontrack.data.formats import SourceFormat
from ontrack.data.readers import (
    ReadReport,
    detect_sources,
)
from ontrack.data.readers.registry import (
    READERS,
    ReadContext,
    ReaderOptions,
    Source,
    Unit,
    files_under,
    forced_sources,
    is_synthetic_spec,
    reader_for,
)
from ontrack.data.samples import AgentSample, SampleConfig, extract_samples
from ontrack.data.scene import Scene
from ontrack.io import atomic_write_bytes, atomic_write_json

__all__ = [
    "FORMAT_VERSION",
    "CacheError",
    "PrepareResult",
    "ReaderOptions",
    "SampleDataset",
    "SourceFormat",
    "SourceSampleCounts",
    "Unit",
    "cache_key",
    "is_synthetic_spec",
    "iter_unit_samples",
    "list_units",
    "prepare_cache",
]

#: Bumped whenever the shard layout or the sample extraction changes meaning.
FORMAT_VERSION = 3


class CacheError(RuntimeError):
    """A cache directory is incomplete, corrupt or was prepared with other settings."""


@dataclass
class SourceSampleCounts:
    """Counts of one source.

    Attributes:
        scenes: scenes read.
        windows: samples produced (one per window and target).
        skipped: reason -> candidates (or files) that produced no sample; reader skips are
            prefixed ``"read: "``.
        repairs: reader repairs inside read scenes.
        warnings: reader warnings (e.g. ``"no drivable area"``).
        skipped_files: ``[path, reason]`` of every file or scene a reader skipped (the
            reader's message), so that commands can name them.
    """

    scenes: int = 0
    windows: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    repairs: Counter[str] = field(default_factory=Counter)
    warnings: Counter[str] = field(default_factory=Counter)
    skipped_files: list[list[str]] = field(default_factory=list)

    def add(self, other: SourceSampleCounts) -> None:
        """Add ``other``'s counts into these."""
        self.scenes += other.scenes
        self.windows += other.windows
        self.skipped.update(other.skipped)
        self.repairs.update(other.repairs)
        self.warnings.update(other.warnings)
        self.skipped_files.extend(other.skipped_files)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (reasons sorted)."""
        return {
            "scenes": self.scenes,
            "windows": self.windows,
            "skipped": dict(sorted(self.skipped.items())),
            "repairs": dict(sorted(self.repairs.items())),
            "warnings": dict(sorted(self.warnings.items())),
            "skipped_files": [list(item) for item in self.skipped_files],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SourceSampleCounts:
        """Inverse of :meth:`to_dict`."""
        return cls(
            int(d["scenes"]),
            int(d["windows"]),
            Counter(d.get("skipped", {})),
            Counter(d.get("repairs", {})),
            Counter(d.get("warnings", {})),
            [list(item) for item in d.get("skipped_files", [])],
        )


# ------------------------------------------------------------------------------ canonical JSON


def _canonical(value: Any) -> Any:
    """A JSON-able, order-stable form of configs (dataclasses, arrays, tuples, paths)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {
            "__type__": type(value).__name__,
            **{k: _canonical(v) for k, v in asdict(value).items()},
        }
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"cannot put a {type(value).__name__} into a cache key")


def _dumps(value: Any) -> str:
    return json.dumps(_canonical(value), sort_keys=True, separators=(",", ":"))


def encode_extras(extras: dict[str, Any]) -> str:
    """Extras as JSON; numpy arrays become ``{"__ndarray__": list, "dtype": str}``."""
    return _dumps(extras)


def _decode_hook(d: dict[str, Any]) -> Any:
    if "__ndarray__" in d:
        return np.asarray(d["__ndarray__"], dtype=np.dtype(d["dtype"]))
    return d


def decode_extras(text: str) -> dict[str, Any]:
    """Inverse of :func:`encode_extras`."""
    out = json.loads(text, object_hook=_decode_hook)
    if not isinstance(out, dict):
        raise CacheError(f"extras: expected a JSON object, got {type(out).__name__}")
    return out


# ------------------------------------------------------------------------------ units


def list_units(
    source: str | os.PathLike[str],
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
) -> tuple[list[Unit], list[tuple[str, str, str]], str | None]:
    """Split a source into units.

    Args:
        source: a path (file or directory, searched as :func:`~ontrack.data.readers.read_scenes`
            does) or, for synthetic scenes, ``"synthetic:N[:SEED]"``.
        format: force a format (``"nuscenes-mini"`` = a ScenarioNet directory of whole nuScenes
            scenes that needs a drivable-area map directory).
        options: reader options.

    Returns:
        ``(units, listing_skips, map_root)``: units in a stable order; ``(source, reason, path)``
        for each file that cannot become a unit (unrecognised, missing, not in a dataset
        index); the nuScenes map directory that will be attached (or None).

    Raises:
        FileNotFoundError: if ``source`` is a path that does not exist.
        ValueError: for a malformed synthetic specification or a format that does not match.
    """
    opts = options or ReaderOptions()
    if format == "synthetic" or (format == "auto" and is_synthetic_spec(source)):
        seeds, _ = READERS["synthetic"].list_units(Source("synthetic", Path(str(source))))
        return seeds, [], None
    p = Path(source).resolve()
    if not p.exists():
        raise FileNotFoundError(f"source {p} does not exist")
    skips: list[tuple[str, str, str]] = []
    if format == "auto":
        found, unrecognised = detect_sources(p)
        skips.extend(("other", "unrecognised file", str(f)) for f in unrecognised)
    else:
        known = opts.nuscenes_map_root is not None
        found = forced_sources(p, format, lambda q: [] if known else detect_sources(q)[0])
    map_root = opts.nuscenes_map_root
    if map_root is None:
        roots = [str(s.path) for s in found if s.format == "nuscenes-map"]
        map_root = roots[0] if roots else None
    if format == "nuscenes-mini" and map_root is None:
        raise ValueError(
            f"format nuscenes-mini: no *_drivable_area.json under {p}; pass nuscenes_map_root"
        )
    units: list[Unit] = []
    for src in found:
        if src.format == "nuscenes-map":
            continue
        got, listing_skips = reader_for(src.format).list_units(src)
        units.extend(got)
        skips.extend(listing_skips)
    return units, skips, map_root


def read_unit(
    unit: Unit, options: ReaderOptions | None = None, map_root: str | None = None
) -> tuple[list[Scene], ReadReport]:
    """Read the scenes of one unit; reader skips, repairs and warnings land in the report."""
    opts = options or ReaderOptions()
    if unit.format not in READERS:
        raise ValueError(f"unit {unit.path}: unknown format {unit.format!r}")
    context = ReadContext(opts, Path(map_root) if map_root is not None else None)
    rep = ReadReport()
    scenes = list(READERS[unit.format].read(Path(unit.path), unit.source, rep, context))
    return scenes, rep


def _unit_counts(unit: Unit, rep: ReadReport) -> SourceSampleCounts:
    c = SourceSampleCounts()
    for sc in rep.sources.values():
        c.scenes += sc.scenes_read
        c.skipped.update({f"read: {k}": v for k, v in sc.skipped.items()})
        c.repairs.update(sc.repairs)
        c.warnings.update(sc.warnings)
    c.skipped_files.extend([path, message] for _, path, message in rep.skipped_items)
    return c


def iter_unit_samples(
    units: Sequence[Unit],
    config: SampleConfig,
    options: ReaderOptions | None = None,
    map_root: str | None = None,
) -> Iterator[tuple[Unit, list[AgentSample], SourceSampleCounts]]:
    """Read each unit and extract its samples (serially), with the unit's counts.

    Each sample's ``extras["source_name"]`` is set to its unit's source.
    """
    for unit in units:
        scenes, rep = read_unit(unit, options, map_root)
        counts = _unit_counts(unit, rep)
        samples: list[AgentSample] = []
        for scene in scenes:
            got, skipped = extract_samples(scene, config)
            for s in got:
                s.extras["source_name"] = unit.source
            samples.extend(got)
            counts.windows += len(got)
            counts.skipped.update(skipped)
        yield unit, samples, counts


# ------------------------------------------------------------------------------ key


def _file_stamp(path: str) -> list[Any]:
    st = os.stat(path)
    return [path, st.st_size, st.st_mtime_ns]


def cache_key(
    units: Sequence[Unit],
    config: SampleConfig,
    options: ReaderOptions | None = None,
    map_root: str | None = None,
    units_per_shard: int = 32,
) -> tuple[str, dict[str, Any]]:
    """Digest of everything a cache's content depends on.

    Returns:
        ``(key, inputs)``: a 20-hex-digit key and the JSON-able inputs it was computed from.
    """
    map_files = files_under(Path(map_root)) if map_root else ()
    inputs: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "sample_config": config,
        "reader_options": options or ReaderOptions(),
        "units_per_shard": units_per_shard,
        "units": [[u.source, u.format, u.path, [_file_stamp(f) for f in u.files]] for u in units],
        "nuscenes_map_root": map_root,
        "nuscenes_map_files": [_file_stamp(f) for f in map_files],
    }
    canonical = _canonical(inputs)
    digest = hashlib.sha256(json.dumps(canonical, sort_keys=True).encode()).hexdigest()
    return digest[:20], canonical


# ------------------------------------------------------------------------------ shard files

_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: dict[str, NDArray[Any]]) -> None:
    """Write an uncompressed ``.npz`` atomically and deterministically (no pickled objects)."""

    def write(f: Any) -> None:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED) as zf:
            for name in sorted(arrays):
                arr = np.ascontiguousarray(arrays[name])
                if arr.dtype.hasobject:
                    raise TypeError(f"{path}: array {name!r} has object dtype")
                info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_TIME)
                info.compress_type = zipfile.ZIP_STORED
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, arr, allow_pickle=False)

    atomic_write_bytes(path, write)


def mmap_npz(path: str | os.PathLike[str]) -> dict[str, NDArray[Any]]:
    """Memory-map every array of an uncompressed ``.npz`` (read-only; object arrays refused).

    Raises:
        CacheError: naming the file and member for a compressed member, an object array or a
            corrupt header.
    """
    p = Path(path)
    out: dict[str, NDArray[Any]] = {}
    try:
        with zipfile.ZipFile(p) as zf, open(p, "rb") as f:
            for info in zf.infolist():
                name = info.filename.removesuffix(".npy")
                if info.compress_type != zipfile.ZIP_STORED:
                    raise CacheError(f"{p}: member {name!r} is compressed; cannot memory-map")
                f.seek(info.header_offset)
                local = f.read(30)
                if local[:4] != b"PK\x03\x04":
                    raise CacheError(f"{p}: member {name!r}: bad local header")
                n_name = int.from_bytes(local[26:28], "little")
                n_extra = int.from_bytes(local[28:30], "little")
                f.seek(info.header_offset + 30 + n_name + n_extra)
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
                else:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
                if dtype.hasobject:
                    raise CacheError(f"{p}: member {name!r} holds Python objects; refused")
                offset = f.tell()
                if math.prod(shape) == 0:
                    out[name] = np.zeros(shape, dtype=dtype)
                else:
                    out[name] = np.memmap(
                        p,
                        dtype=dtype,
                        mode="r",
                        offset=offset,
                        shape=tuple(shape),
                        order="F" if fortran else "C",
                    )
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise CacheError(f"{p}: cannot read shard: {exc}") from exc
    return out


def samples_to_arrays(samples: Sequence[AgentSample], config: SampleConfig) -> dict[str, Any]:
    """Pack samples into the shard arrays, column by column of :data:`ontrack.data.schema.FIELDS`.

    Fixed fields and poses are stacked; each ragged group is concatenated, with
    ``<group>_offsets`` (``B + 1`` int64); strings are unicode columns and the extras one JSON
    column ``extras_json``; ``split_key`` repeats ``extras["split_key"]`` so that splitting a
    cache reads one column.
    """
    out: dict[str, Any] = {}
    for f in schema.fields_of_kind("fixed", "pose"):
        dtype = np.dtype(f.dtype)
        if samples:
            out[f.name] = np.stack([np.asarray(getattr(s, f.name), dtype=dtype) for s in samples])
        else:
            out[f.name] = np.zeros((0, *schema.resolve_shape(f, config)), dtype=dtype)
    for group in schema.RAGGED_GROUPS.values():
        lengths = [len(getattr(s, group.fields[0])) for s in samples]
        out[f"{group.name}_offsets"] = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
    for f in schema.fields_of_kind("ragged"):
        dtype = np.dtype(f.dtype)
        parts = [np.asarray(getattr(s, f.name), dtype=dtype) for s in samples]
        empty = np.zeros(schema.resolve_shape(f, config, ragged_length=0), dtype=dtype)
        out[f.name] = np.concatenate(parts) if parts else empty
    for f in schema.fields_of_kind("string"):
        out[f.name] = np.array([getattr(s, f.name) for s in samples], dtype=np.str_)
    out["split_key"] = np.array([str(s.extras.get("split_key", "")) for s in samples], np.str_)
    out["extras_json"] = np.array([encode_extras(s.extras) for s in samples], dtype=np.str_)
    return out


def sample_from_arrays(arrays: dict[str, NDArray[Any]], i: int) -> AgentSample:
    """Sample ``i`` of a shard's arrays (copies out of any memory map)."""
    values: dict[str, Any] = {}
    for f in schema.fields_of_kind("fixed", "pose"):
        value = np.array(arrays[f.name][i])
        values[f.name] = float(value) if f.kind == "pose" and not f.shape else value
    for group in schema.RAGGED_GROUPS.values():
        lo, hi = (int(v) for v in arrays[f"{group.name}_offsets"][i : i + 2])
        for name in group.fields:
            values[name] = np.array(arrays[name][lo:hi])
    for f in schema.fields_of_kind("string"):
        values[f.name] = str(arrays[f.name][i])
    (extras,) = schema.fields_of_kind("extras")
    values[extras.name] = decode_extras(str(arrays["extras_json"][i]))
    return AgentSample(**values)


# ------------------------------------------------------------------------------ preparation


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


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _run_shard(job: _ShardJob) -> dict[str, Any]:
    """Worker: read the shard's units, extract samples, write the shard, return its record."""
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    directory = Path(job.directory)
    per_source: dict[str, SourceSampleCounts] = {}
    samples: list[AgentSample] = []
    for unit, got, counts in iter_unit_samples(job.units, job.config, job.options, job.map_root):
        per_source.setdefault(unit.source, SourceSampleCounts()).add(counts)
        samples.extend(got)
    arrays = samples_to_arrays(samples, job.config)
    npz = directory / f"{_shard_name(job.shard)}.npz"
    write_npz(npz, arrays)
    record = {
        "shard": job.shard,
        "file": npz.name,
        "num_samples": len(samples),
        "size": npz.stat().st_size,
        "sha256": _sha256(npz),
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
    if record.get("size") != npz.stat().st_size or record.get("sha256") != _sha256(npz):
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


def _progress(total: int, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="shards", unit="shard", disable=not enabled or None)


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

    Returns:
        A :class:`PrepareResult`.

    Raises:
        ValueError: for bad shard arguments.
        CacheError: if the cache directory holds a different key's config.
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
    directory.mkdir(parents=True, exist_ok=True)
    config_path = directory / "config.json"
    if config_path.is_file():
        old = json.loads(config_path.read_text())
        if old.get("key") != key:
            raise CacheError(f"{config_path}: belongs to key {old.get('key')!r}, not {key!r}")
    else:
        atomic_write_json(config_path, {"key": key, "inputs": inputs, "source": str(source)})
    chunks = [tuple(units[i : i + units_per_shard]) for i in range(0, len(units), units_per_shard)]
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
    bar.update(reused)
    try:
        if workers <= 0 or len(jobs) <= 1:
            for job in jobs:
                rec = _run_shard(job)
                written += 1
                samples += int(rec["num_samples"])
                bar.update(1)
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
                    bar.update(1)
    finally:
        bar.close()
    manifest = _maybe_write_manifest(directory, key, len(chunks), listing_skips, cfg)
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
    totals: dict[str, SourceSampleCounts] = {}
    for rec in records:
        for name, d in rec["sources"].items():
            totals.setdefault(name, SourceSampleCounts()).add(SourceSampleCounts.from_dict(d))
    for name, reason, path in listing_skips:
        counts = totals.setdefault(name, SourceSampleCounts())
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
            {"file": r["file"], "num_samples": r["num_samples"], "sha256": r["sha256"]}
            for r in records
        ],
        "sources": {k: v.to_dict() for k, v in sorted(totals.items())},
        "skipped": dict(sorted(skipped.items())),
        "listing_skipped": [list(s) for s in listing_skips],
    }
    atomic_write_json(directory / "manifest.json", manifest)
    return manifest


# ------------------------------------------------------------------------------ loading


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of a complete cache directory.

    Raises:
        CacheError: when the directory has no manifest (preparation not finished) or it is
            unreadable.
    """
    p = Path(path) / "manifest.json"
    if not p.is_file():
        raise CacheError(
            f"{Path(path)}: no manifest.json: the cache is incomplete (preparation was interrupted "
            "or other shard jobs are still running); run `ontrack data prepare` again"
        )
    try:
        manifest: dict[str, Any] = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise CacheError(f"{p}: corrupt manifest: {exc}") from exc
    if manifest.get("format_version") != FORMAT_VERSION:
        raise CacheError(
            f"{p}: format_version {manifest.get('format_version')!r}, this ontrack reads "
            f"{FORMAT_VERSION}; prepare the cache again"
        )
    return manifest


class SampleDataset(torch.utils.data.Dataset[AgentSample]):
    """Samples of a prepared cache, memory-mapped shard by shard on first use.

    Each process (e.g. each DataLoader worker) maps the shards it touches lazily and keeps at
    most ``max_open_shards`` mapped; nothing but the manifest is read at construction.

    Args:
        path: the cache directory ``<out>/<key>`` (with ``manifest.json``).
        indices: optional subset (global sample indices) this dataset exposes, in order.
        max_open_shards: shards kept mapped per process.

    Raises:
        CacheError: for an incomplete cache or a wrong format version.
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
        if indices is None:
            self.indices = np.arange(total, dtype=np.int64)
        else:
            self.indices = np.asarray(indices, dtype=np.int64)
            if len(self.indices) and (self.indices.min() < 0 or self.indices.max() >= total):
                raise IndexError(f"indices: expected values in [0, {total})")
        self.max_open_shards = max_open_shards
        self._open: OrderedDict[int, dict[str, NDArray[Any]]] = OrderedDict()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_open"] = OrderedDict()  # maps are per process
        return state

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def num_samples_total(self) -> int:
        """Samples in the whole cache (ignoring ``indices``)."""
        return int(self._starts[-1])

    def _arrays(self, shard: int) -> dict[str, NDArray[Any]]:
        arrays = self._open.get(shard)
        if arrays is None:
            arrays = mmap_npz(self.shard_files[shard])
            self._open[shard] = arrays
            while len(self._open) > self.max_open_shards:
                self._open.popitem(last=False)
        else:
            self._open.move_to_end(shard)
        return arrays

    def locate(self, index: int) -> tuple[int, int]:
        """(shard, position in shard) of global sample ``index``."""
        shard = int(np.searchsorted(self._starts, index, side="right") - 1)
        return shard, int(index - self._starts[shard])

    def __getitem__(self, i: int) -> AgentSample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        shard, j = self.locate(int(self.indices[i]))
        return sample_from_arrays(self._arrays(shard), j)

    def split_keys(self) -> list[str]:
        """Split key of every sample of the whole cache (reads only that column)."""
        keys: list[str] = []
        for f in self.shard_files:
            with np.load(f, allow_pickle=False) as z:
                keys.extend(str(k) for k in z["split_key"])
        return keys

    def subset(self, indices: Sequence[int]) -> SampleDataset:
        """A dataset over the given global indices of the same cache."""
        return SampleDataset(self.path, indices, self.max_open_shards)
