"""The on-disk format of a cache: its key, the shard arrays, the extras JSON and the manifest.

Shards hold only plain numpy arrays (no pickled objects): the compact columns of
:mod:`~ontrack.data.cache.compact` for the fixed, pose and ragged fields, strings as unicode
arrays, and the per-sample ``extras`` as JSON (arrays tagged and restored).
Shards are written byte-for-byte deterministically (fixed zip timestamps, sorted members).
"""

from __future__ import annotations

import hashlib
import json
import math
import mmap
import os
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ontrack.data import schema
from ontrack.data.cache.compact import MAP_GROUPS, bits_equal
from ontrack.data.cache.compact_decode import ShardColumns
from ontrack.data.cache.compact_encode import encode_columns
from ontrack.data.readers.registry import (
    ReaderOptions,
    Unit,
    files_under,
)
from ontrack.data.samples import AgentSample, SampleConfig, SceneContext
from ontrack.io import atomic_write_bytes

#: Bumped whenever the shard layout or the sample extraction changes meaning (4: samples carry
#: ``extras["map_coverage"]``; manifests record each shard's size; 5: the compact columns of
#: :mod:`ontrack.data.cache.compact`).
FORMAT_VERSION = 5

#: The file whose presence marks a cache directory complete (written last by ``prepare``).
MANIFEST_FILE = "manifest.json"


class CacheError(ValueError):
    """A cache directory is incomplete, corrupt or was prepared with other settings.

    A ``ValueError``: like any other bad input, commands report it in one line (exit 2).
    """


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, as hex (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify_shard(path: str | os.PathLike[str], record: dict[str, Any]) -> None:
    """Check a shard file against its manifest record (size, then SHA-256).

    Costs one read of the file (about 0.8 ms per MB here; see the README's Data section):
    :class:`~ontrack.data.cache.SampleDataset` does it once per shard and process.

    Args:
        path: the shard ``.npz``.
        record: its entry of the manifest's ``shards`` (``sha256`` and, from format 4, ``size``).

    Raises:
        CacheError: naming the shard when it is missing, has another size or other bytes than
            the manifest says: the cache is corrupt and must be prepared again.
    """
    p = Path(path)
    again = (
        "the cache is corrupt: run `ontrack data prepare` again with the same source and "
        "settings (it rewrites the damaged shards)"
    )
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise CacheError(f"{p}: listed in the manifest, cannot be read ({exc}); {again}") from exc
    expected_size = record.get("size")
    if expected_size is not None and size != int(expected_size):
        raise CacheError(f"{p}: {size} bytes, the manifest says {expected_size}; {again}")
    digest = sha256_file(p)
    if digest != record.get("sha256"):
        raise CacheError(
            f"{p}: sha256 {digest[:16]}... differs from the manifest's "
            f"{str(record.get('sha256'))[:16]}...; {again}"
        )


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
            # One map of the whole file, shared by its arrays (they keep it open): mapping
            # each member on its own cost a system call and a Python object per array.
            whole = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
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
                count = math.prod(shape)
                if count == 0:
                    out[name] = np.zeros(shape, dtype=dtype)
                    continue
                flat = np.frombuffer(whole, dtype=dtype, count=count, offset=f.tell())
                out[name] = flat.reshape(shape, order="F" if fortran else "C")
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise CacheError(f"{p}: cannot read shard: {exc}") from exc
    return out


def samples_to_arrays(
    samples: Sequence[AgentSample],
    config: SampleConfig,
    contexts: Sequence[SceneContext | None] | None = None,
) -> dict[str, Any]:
    """Pack samples into the shard arrays (the compact columns of :mod:`.compact`).

    Fixed, pose and ragged fields get the columns of
    :func:`~ontrack.data.cache.compact.encode_columns` (map rows referenced into world rows of
    ``contexts`` where that is smaller); ``<group>_offsets`` (``B + 1`` int64) bound each
    sample's ragged rows; strings are unicode columns and the extras one JSON column
    ``extras_json``; ``split_key`` repeats ``extras["split_key"]`` so that splitting a cache
    reads one column.

    Every sample is read back before the arrays are returned; a map group whose rows differ
    in any bit is stored inline instead (exact by construction).

    Raises:
        RuntimeError: naming the sample and fields when a sample still reads back otherwise
            (a codec bug, never a property of the data).
    """
    inline: frozenset[str] = frozenset()
    by_field = {name: g.name for g in MAP_GROUPS for name in g.fields}
    while True:
        out = encode_columns(samples, config, contexts, inline)
        for group in schema.RAGGED_GROUPS.values():
            lengths = [len(getattr(s, group.fields[0])) for s in samples]
            out[f"{group.name}_offsets"] = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
        for f in schema.fields_of_kind("string"):
            out[f.name] = np.array([getattr(s, f.name) for s in samples], dtype=np.str_)
        out["split_key"] = np.array([str(s.extras.get("split_key", "")) for s in samples], np.str_)
        out["extras_json"] = np.array([encode_extras(s.extras) for s in samples], dtype=np.str_)
        back = samples_from_arrays(dict(out), range(len(samples)))  # memos stay out of `out`
        wrong = {
            name for a, b in zip(back, samples, strict=True) for name in differing_fields(a, b)
        }
        if not wrong:
            return out
        groups = {by_field[name] for name in wrong if name in by_field}
        if wrong - set(by_field) or groups <= inline:
            raise RuntimeError(f"cache shard: fields {sorted(wrong)} do not read back exactly")
        inline = inline | groups


def differing_fields(a: AgentSample, b: AgentSample) -> list[str]:
    """Names of the fields of two samples that differ in any bit (extras compared as JSON)."""
    out = [
        f.name
        for f in schema.FIELDS
        if f.kind != "extras" and not bits_equal(getattr(a, f.name), getattr(b, f.name))
    ]
    if encode_extras(a.extras) != encode_extras(b.extras):
        out.append("extras")
    return out


def samples_from_arrays(
    arrays: dict[str, NDArray[Any]], rows: Sequence[int], columns: ShardColumns | None = None
) -> list[AgentSample]:
    """Samples ``rows`` of a shard's arrays, decoded together (copies out of any memory map).

    Args:
        arrays: the shard's arrays.
        rows: positions of the samples in the shard.
        columns: ``ShardColumns(arrays)`` when kept from an earlier call (a
            :class:`~ontrack.data.cache.SampleDataset` keeps one per open shard); resolved
            (and checked) for this call when None.
    """
    decoded = (columns or ShardColumns(arrays)).decode(rows)
    out = []
    for i, values in zip(rows, decoded, strict=True):
        for f in schema.fields_of_kind("string"):
            values[f.name] = str(arrays[f.name][i])
        values["extras"] = decode_extras(str(arrays["extras_json"][i]))
        out.append(AgentSample(**values))
    return out


def sample_from_arrays(arrays: dict[str, NDArray[Any]], i: int) -> AgentSample:
    """Sample ``i`` of a shard's arrays (copies out of any memory map)."""
    return samples_from_arrays(arrays, [i])[0]


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of a complete cache directory.

    Raises:
        CacheError: when the directory has no manifest (preparation not finished) or it is
            unreadable.
    """
    p = Path(path) / MANIFEST_FILE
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
    shards = manifest.get("shards")
    if not isinstance(shards, list) or not all(
        isinstance(e, dict) and {"file", "num_samples", "sha256"} <= set(e) for e in shards
    ):
        raise CacheError(
            f"{p}: shards: expected a list of {{file, num_samples, sha256}} entries; "
            "prepare the cache again"
        )
    return manifest
