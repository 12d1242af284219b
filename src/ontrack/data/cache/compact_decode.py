"""The loader's side of the compact shard columns (:mod:`~ontrack.data.cache.compact`).

:class:`ShardColumns` resolves a shard's columns once, when the shard is opened: each field's
codec, the world rows of each map group as one float64 table, every sample's frame parameters,
the offsets as int64; every offset and run is checked against the arrays it indexes then, so
decoding a batch (:meth:`ShardColumns.decode`) is one compiled loop per field over the
shard's own columns (``_kernels``: map rows moved into each sample's agent frame, masked
fields and packed masks put in place), with no index arrays and no checks built per batch.
A shuffled batch falls into several shards: this keeps the cost of each shard's part close to
the work its samples need.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ontrack.data import schema
from ontrack.data.cache import _kernels
from ontrack.data.cache.compact import (
    GROUP_OF_FIELD,
    MAP_GROUPS,
    MASKED_BY,
    Arrays,
    MapGroup,
    frame_parameters,
)

#: Codecs of a fixed or pose field (:mod:`~ontrack.data.cache.compact`).
_PLAIN, _BITS, _INT8, _MASKED = range(4)

#: Fixed and pose fields (not a map group's), masks before the fields they mask.
_FIXED_MASKS_FIRST = tuple(
    sorted(
        (f for f in schema.fields_of_kind("fixed", "pose") if f.name not in GROUP_OF_FIELD),
        key=lambda f: f.name in MASKED_BY,
    )
)


def _offsets(arrays: Arrays, name: str, samples: int, entries: int) -> NDArray[np.int64]:
    """Column ``name`` as int64 offsets of ``samples`` samples into ``entries`` entries.

    Raises:
        ValueError: naming the column unless it starts at 0, never decreases and ends at
            ``entries``.
    """
    offsets = np.ascontiguousarray(arrays[name], dtype=np.int64)
    if offsets.shape != (samples + 1,) or offsets[0] != 0 or offsets[-1] != entries:
        raise ValueError(
            f"shard column {name!r}: expected {samples + 1} offsets from 0 to {entries}, "
            f"got shape {offsets.shape}"
        )
    if np.any(np.diff(offsets) < 0):
        raise ValueError(f"shard column {name!r}: offsets decrease")
    return offsets


@dataclass(frozen=True)
class _Field:
    """A fixed or pose field's codec, its stored values and each sample's shape."""

    name: str
    codec: int
    values: NDArray[Any]
    shape: tuple[int, ...]
    dtype: np.dtype[Any]
    mask: str = ""
    offsets: NDArray[np.int64] | None = None
    entries: int = 0
    width: int = 0


@dataclass(frozen=True)
class _Rows:
    """A map group's stored rows and each sample's runs of them (inline: one run a sample).

    Attributes:
        table: ``(R, width)`` float64 world rows, or the float32 agent-frame rows.
        runs: ``(run_offsets, run_start, run_length)`` int64 (``B + 1``, ``n``, ``n``).
        loop: the ``_kernels`` loop that moves (or copies) them.
        counts: ``(B,)`` each sample's rows.
    """

    table: NDArray[Any]
    runs: tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]
    loop: Any
    counts: NDArray[np.int64]


def _group_rows(arrays: Arrays, group: MapGroup, samples: int) -> _Rows:
    """A group's columns resolved, every run checked to lie within the stored rows."""
    name = group.name
    if f"{name}@inline" in arrays:
        table = arrays[f"{name}@inline"]
        first = _offsets(arrays, f"{name}@inline_offsets", samples, len(table))
        runs = (np.arange(samples + 1, dtype=np.int64), first[:-1], np.diff(first))
        loop = _kernels.copy_polylines if group.kind == _kernels.POLYLINE else _kernels.copy_rows
    else:
        columns = [arrays[f"{name}@world{j}"] for j in range(group.width)]
        table = np.stack(columns, axis=1).astype(np.float64)
        start = np.ascontiguousarray(arrays[f"{name}@run_start"], dtype=np.int64)
        length = np.ascontiguousarray(arrays[f"{name}@run_length"], dtype=np.int64)
        run_offsets = _offsets(arrays, f"{name}@run_offsets", samples, len(start))
        inside = not len(start) or (start.min() >= 0 and (start + length).max() <= len(table))
        if len(length) != len(start) or not inside or (len(length) and length.min() < 0):
            raise ValueError(f"shard column {name!r}@run_*: runs outside the {len(table)} rows")
        runs = (run_offsets, start, length)
        loop = _kernels.MOVERS[group.kind]
    if table.ndim != 2 or table.shape[1] != group.width:
        raise ValueError(f"shard group {name!r}: expected rows of {group.width}, got {table.shape}")
    bounds = np.concatenate([[0], np.cumsum(runs[2])]).astype(np.int64)
    return _Rows(table, runs, loop, bounds[runs[0][1:]] - bounds[runs[0][:-1]])


def _resolve_field(arrays: Arrays, f: schema.SampleField, samples: int) -> _Field:
    """A fixed or pose field's codec and columns, their shapes checked."""
    name = f.name
    shape = tuple(int(n) for n in arrays[f"{name}@shape"].tolist())
    dtype = np.dtype(f.dtype)
    size = math.prod(shape)
    if name in arrays:
        field = _Field(name, _PLAIN, arrays[name], shape, dtype)
        want: tuple[int, ...] = (samples, *shape)
    elif f"{name}@bits" in arrays:
        field = _Field(name, _BITS, arrays[f"{name}@bits"], shape, dtype)
        want = (samples, (size + 7) // 8)
    elif f"{name}@int8" in arrays:
        field = _Field(name, _INT8, arrays[f"{name}@int8"], shape, dtype)
        want = (samples, *shape)
    elif f"{name}@masked" in arrays:
        values = arrays[f"{name}@masked"]
        mask = MASKED_BY[name]
        offsets = _offsets(arrays, f"{mask}@offsets", samples, len(values))
        axes = len(arrays[f"{mask}@shape"])
        entries, width = math.prod(shape[:axes]), math.prod(shape[axes:])
        field = _Field(name, _MASKED, values, shape, dtype, mask, offsets, entries, width)
        want = (len(values), *shape[axes:])
    else:
        raise KeyError(f"shard has no column for field {name!r}")
    if field.values.shape != want:
        raise ValueError(f"shard column of {name!r}: shape {field.values.shape}, expected {want}")
    return field


class ShardColumns:
    """A shard's compact columns, resolved and checked once; decodes batches of its samples.

    Args:
        arrays: the shard's arrays (:func:`~ontrack.data.cache.compact_encode.encode_columns`
            and the ``<group>_offsets`` of the ragged groups), e.g. memory-mapped.

    Raises:
        KeyError: for a field without any column.
        ValueError: naming the column whose shape, offsets or runs do not fit the arrays they
            index, or whose sample entry counts differ from their masks' (a damaged shard).
    """

    def __init__(self, arrays: Arrays) -> None:
        samples = len(arrays["origin"])
        self.samples = samples
        self.fields = [_resolve_field(arrays, f, samples) for f in _FIXED_MASKS_FIRST]
        rotation, translation = arrays["frame@rotation"], arrays["frame@translation"]
        frames = frame_parameters(arrays["origin"], arrays["yaw"], rotation, translation)
        self.frames = np.ascontiguousarray(frames)
        self.yaw: list[float] = np.asarray(arrays["yaw"], dtype=np.float64).tolist()
        self.polyline_slots = math.prod(arrays["polyline_valid@shape"].tolist())
        self.groups = {g.name: _group_rows(arrays, g, samples) for g in MAP_GROUPS}
        self._check_counts(arrays)
        self.run_ids = arrays.get("centerline_polyline@starts")
        self.plain_run_ids = arrays.get("centerline_polyline")
        self.line_offsets = np.ascontiguousarray(arrays["centerline_offsets"], dtype=np.int64)

    def _check_counts(self, arrays: Arrays) -> None:
        """Every sample's entries and rows are as many as its masks and offsets say."""
        every = np.arange(self.samples, dtype=np.int64)
        masks = {f.name: self._field(f, every, {}) for f in self.fields if f.dtype == np.bool_}
        for f in self.fields:
            if f.codec == _MASKED:
                assert f.offsets is not None
                set_ = masks[f.mask].reshape(self.samples, f.entries).sum(axis=1)
                if not np.array_equal(set_, np.diff(f.offsets)):
                    raise ValueError(f"shard column {f.name!r}: counts differ from {f.mask!r}")
        valid = masks["polyline_valid"].reshape(self.samples, self.polyline_slots).sum(axis=1)
        if not np.array_equal(self.groups["polyline"].counts, valid):
            raise ValueError("shard: polyline rows do not match polyline_valid")
        for ragged in ("centerline", "area"):
            rows = int(self.groups[ragged].counts.sum())
            offsets = _offsets(arrays, f"{ragged}_offsets", self.samples, rows)
            if not np.array_equal(np.diff(offsets), self.groups[ragged].counts):
                raise ValueError(f"shard column {ragged + '_offsets'!r}: not the rows' counts")
        lines = int(self.groups["centerline"].counts.sum())
        if "centerline_polyline" in arrays:
            if len(arrays["centerline_polyline"]) != lines:
                raise ValueError(f"shard column 'centerline_polyline': expected {lines} rows")
        elif 8 * len(arrays["centerline_polyline@starts"]) < lines:
            raise ValueError(f"shard column 'centerline_polyline@starts': under {lines} flags")

    def _field(self, f: _Field, rows: NDArray[np.int64], done: Arrays) -> NDArray[Any]:
        """Field ``f`` of the samples ``rows``, ``(b, *shape)`` (its mask already in ``done``)."""
        b = len(rows)
        if f.codec == _PLAIN:
            return f.values[rows]
        if f.codec == _INT8:
            return f.values[rows].astype(f.dtype)
        if f.codec == _BITS:
            size = math.prod(f.shape)
            out = np.empty((b, size), np.bool_)
            _kernels.unpack_rows(f.values, rows, out)
            return out.reshape(b, *f.shape)
        out = np.zeros((b, *f.shape), f.values.dtype)
        flat = done[f.mask].reshape(b, f.entries)
        values = f.values.reshape(len(f.values), f.width)
        if not _kernels.scatter_masked(flat, rows, f.offsets, values, out.reshape(-1, f.width)):
            raise ValueError(f"shard column {f.name!r}: entry counts differ from {f.mask!r}")
        return out

    def _moved(self, name: str, rows: NDArray[np.int64], head: Any, tail: Any, *mask: Any) -> Any:
        group = self.groups[name]
        return group.loop(group.table, rows, *group.runs, self.frames, *mask, head, tail)

    def decode(self, rows: Sequence[int]) -> list[dict[str, Any]]:
        """The fixed, pose and ragged fields of the samples ``rows`` (of ``0 .. B - 1``).

        Each field is decoded for all the samples at once, into one array; a sample's values
        are views of it.

        Returns:
            One dict per sample, field name -> value (arrays; a shape-``()`` pose a float).
        """
        index = np.asarray(rows, dtype=np.int64).reshape(-1)
        if len(index) and (index.min() < 0 or index.max() >= self.samples):
            raise IndexError(f"rows: expected values in [0, {self.samples})")
        fixed: Arrays = {}
        for f in self.fields:
            if f.name != "yaw":
                fixed[f.name] = self._field(f, index, fixed)
        valid = fixed["polyline_valid"]
        flat = valid.reshape(len(index), self.polyline_slots)
        line_counts = self.groups["centerline"].counts[index]
        edge_counts = self.groups["area"].counts[index]
        lines, edges = int(line_counts.sum()), int(edge_counts.sum())
        position, direction, points, heading, edge_rows, run_ids = _carve(
            ((flat.size, 2), np.float32),
            ((flat.size, 2), np.float32),
            ((lines, 2), np.float32),
            ((lines, 1), np.float32),
            ((edges, 8), np.float32),
            ((lines,), np.int64),
        )
        position[...] = 0.0
        direction[...] = 0.0
        if not self._moved("polyline", index, position, direction, flat):
            raise ValueError("shard: polyline rows do not match polyline_valid")
        fixed["polyline_position"] = position.reshape(*valid.shape, 2)
        fixed["polyline_direction"] = direction.reshape(*valid.shape, 2)
        self._moved("centerline", index, points, heading)
        self._moved("area", index, edge_rows, edge_rows[:, 2:])
        line_bounds = _bounds(line_counts)
        ragged: dict[str, list[Any]] = {
            "centerline_points": _split(points, line_bounds),
            "centerline_yaw": _split(heading.reshape(-1), line_bounds),
            "centerline_polyline": _split(self._run_ids(index, run_ids), line_bounds),
            "area_edges": _split(edge_rows.reshape(-1, 4, 2), _bounds(edge_counts)),
        }
        ragged["yaw"] = [self.yaw[i] for i in index.tolist()]
        columns: dict[str, list[Any]] = {name: list(value) for name, value in fixed.items()}
        columns.update(ragged)
        per_sample = zip(*columns.values(), strict=True)
        return [dict(zip(columns, values, strict=True)) for values in per_sample]

    def _run_ids(self, rows: NDArray[np.int64], out: NDArray[np.int64]) -> NDArray[np.int64]:
        """``centerline_polyline`` of the samples, concatenated, written to ``out``."""
        if self.run_ids is not None:
            _kernels.run_ids(self.run_ids, rows, self.line_offsets, out)
            return out
        assert self.plain_run_ids is not None
        at = 0
        for lo, hi in zip(
            self.line_offsets[rows].tolist(), self.line_offsets[rows + 1].tolist(), strict=True
        ):
            out[at : at + hi - lo] = self.plain_run_ids[lo:hi]
            at += hi - lo
        return out


def _carve(*arrays: tuple[tuple[int, ...], Any]) -> list[NDArray[Any]]:
    """New arrays of the given shapes and dtypes, all views of one allocation (8-byte aligned).

    One block instead of several: freed together, the allocator serves the next batch's from
    the same memory instead of new pages (each first touch of a page is a fault).
    """
    sizes = [math.prod(shape) * np.dtype(dtype).itemsize for shape, dtype in arrays]
    ends = np.cumsum([-(-n // 8) * 8 for n in sizes]).tolist()
    block = np.empty(ends[-1] if ends else 0, np.uint8)
    starts = [0, *ends[:-1]]
    return [
        block[at : at + n].view(dtype).reshape(shape)
        for (shape, dtype), at, n in zip(arrays, starts, sizes, strict=True)
    ]


def _bounds(counts: NDArray[np.int64]) -> list[int]:
    """``[0, c0, c0 + c1, ...]``: where each sample's rows start, and the end."""
    bounds: list[int] = np.concatenate([[0], np.cumsum(counts)]).tolist()
    return bounds


def _split(values: NDArray[Any], bounds: list[int]) -> list[NDArray[Any]]:
    """``values`` cut into the consecutive pieces between ``bounds`` (views)."""
    return [values[lo:hi] for lo, hi in itertools.pairwise(bounds)]


def decode_columns(arrays: Arrays, rows: Sequence[int]) -> list[dict[str, Any]]:
    """The fixed, pose and ragged fields of the samples ``rows`` of a shard's arrays.

    Resolves the columns for this call (:class:`ShardColumns` keeps them for many).
    """
    return ShardColumns(arrays).decode(rows)
