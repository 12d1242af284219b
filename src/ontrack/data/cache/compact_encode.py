"""The writer's side of the compact shard columns (:mod:`~ontrack.data.cache.compact`).

:func:`encode_columns` gives the columns of a shard's fixed, pose and ragged fields; a map
group's rows are referenced into the world rows of the samples' scene contexts
(:func:`match_rows` finds each one) where that is smaller, else stored inline.
"""

from __future__ import annotations

import hashlib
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
    bits_equal,
    frame_parameters,
)
from ontrack.data.samples import AgentSample, SampleConfig, SceneContext


def _row_bits(rows: NDArray[Any]) -> NDArray[np.uint32]:
    """The bits of each float32 row, ``(n, width)`` uint32."""
    return np.ascontiguousarray(rows, dtype=np.float32).view(np.uint32)


@dataclass(frozen=True)
class WorldRows:
    """A context's world rows of a group, with the order that finds those near a point.

    Attributes:
        rows: ``(m, width)`` float64 world rows.
        by_x: row indices sorted by the rows' first coordinate.
        xy: ``(m, 2)`` the rows' first points in that order.
    """

    rows: NDArray[np.float64]
    by_x: NDArray[np.int64]
    xy: NDArray[np.float64]

    @classmethod
    def of(cls, rows: NDArray[np.float64]) -> WorldRows:
        """Index ``rows`` (one sort)."""
        by_x = np.argsort(rows[:, 0], kind="stable")
        return cls(rows, by_x, np.ascontiguousarray(rows[by_x, :2]))

    def near(self, origin: NDArray[np.float64], reach: float) -> NDArray[np.int64]:
        """Indices, ascending, of the rows whose first point lies within ``reach`` of ``origin``."""
        x = float(origin[0])
        lo, hi = np.searchsorted(self.xy[:, 0], [x - reach - 1.0, x + reach + 1.0])
        d = self.xy[lo:hi] - origin
        inside = np.flatnonzero(d[:, 0] ** 2 + d[:, 1] ** 2 <= reach * reach)
        near: NDArray[np.int64] = np.sort(self.by_x[lo + inside])
        return near


def match_rows(
    group: MapGroup,
    sample: AgentSample,
    frame: NDArray[np.float64],
    world: WorldRows | None,
) -> NDArray[np.int64] | None:
    """The world row behind each of a sample's map rows, or None when one has none.

    A world row matches when :func:`~ontrack.data.cache._kernels.move_rows` (the loader's
    transform) moves it to exactly the sample's row (the first such row in world order, found
    through a hash table of the moved rows' bits). Only world rows whose first point lies
    within the sample's farthest first point (+1 m) of its origin are tried (every row's first
    point is a point of the map piece, the same distance away in both frames).

    Args:
        group: the group.
        sample: the sample.
        frame: ``(1, 11)`` its :func:`frame_parameters`.
        world: its context's world rows of the group.
    """
    rows = group.rows(sample)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    if world is None or len(world.rows) == 0:
        return None
    reach = float(np.hypot(rows[:, 0], rows[:, 1]).max()) + 1.0
    near = world.near(frame[0, :2], reach)
    if len(near) == 0:
        return None
    moved = _kernels.move_rows(world.rows[near], frame, group.kind)
    at = _kernels.find_rows(_row_bits(moved), _row_bits(rows))
    if at is None:
        return None
    found: NDArray[np.int64] = near[at]
    return found


def _runs(index: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(starts, lengths)`` of the runs of consecutive values of ``index``."""
    if len(index) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    brk = np.flatnonzero(np.diff(index) != 1) + 1
    starts = np.concatenate([[0], brk])
    lengths = np.diff(np.concatenate([starts, [len(index)]]))
    return index[starts], lengths


def _offsets(lengths: Sequence[int]) -> NDArray[np.int64]:
    return np.concatenate([[0], np.cumsum(np.asarray(lengths, dtype=np.int64))]).astype(np.int64)


def _narrowest_float(column: NDArray[np.float64]) -> NDArray[Any]:
    """The column as float32 when that is exact (bit for bit), else as it is."""
    narrow = column.astype(np.float32)
    if bits_equal(narrow.astype(np.float64), column):
        return narrow
    return column


def _encode_inline(group: MapGroup, samples: Sequence[AgentSample]) -> Arrays:
    rows = [group.rows(s) for s in samples]
    empty = np.zeros((0, group.width), np.float32)
    return {
        f"{group.name}@inline": np.concatenate(rows) if rows else empty,
        f"{group.name}@inline_offsets": _offsets([len(r) for r in rows]),
    }


def _encode_world(
    group: MapGroup,
    samples: Sequence[AgentSample],
    frames: NDArray[np.float64],
    contexts: Sequence[SceneContext | None],
) -> Arrays | None:
    """The world-referenced columns of a group, or None when a row has no world row."""
    if any(ctx is None for ctx in contexts):
        return None
    world_of: dict[int, tuple[bytes, WorldRows | None]] = {}
    for ctx in contexts:
        if ctx is not None and id(ctx) not in world_of:
            rows_of = group.world(ctx)
            digest = b"" if rows_of is None else hashlib.blake2b(rows_of.tobytes()).digest()
            world_of[id(ctx)] = (digest, None if rows_of is None else WorldRows.of(rows_of))
    if len({world_of[id(ctx)][0] for ctx in contexts}) == len(samples):
        # no two samples share a map: each world row would be stored for one sample, in no
        # fewer bytes than its agent-frame row, so the inline columns win (exactly as the size
        # comparison would find, without matching any row)
        return None
    per_sample: list[tuple[bytes, NDArray[np.int64]]] = []
    for k, (s, ctx) in enumerate(zip(samples, contexts, strict=True)):
        digest, indexed = world_of[id(ctx)]
        index = match_rows(group, s, frames[k : k + 1], indexed)
        if index is None:
            return None
        per_sample.append((digest, index))
    worlds = {digest: world for digest, world in world_of.values()}
    used: dict[bytes, list[NDArray[np.int64]]] = {}
    for digest, index in per_sample:
        used.setdefault(digest, []).append(index)
    blocks: dict[bytes, tuple[int, NDArray[np.int64]]] = {}
    tables, at = [], 0
    for digest, parts in used.items():
        rows = np.unique(np.concatenate(parts))
        found = worlds[digest]
        if len(rows):
            assert found is not None
            tables.append(found.rows[rows])
        blocks[digest] = (at, rows)
        at += len(rows)
    table = np.concatenate(tables) if tables else np.zeros((0, group.width))
    starts, lengths, counts = [], [], []
    for digest, index in per_sample:
        at, rows = blocks[digest]
        first, length = _runs(np.searchsorted(rows, index) + at)
        starts.append(first)
        lengths.append(length)
        counts.append(len(first))
    out: Arrays = {
        f"{group.name}@world{j}": _narrowest_float(table[:, j]) for j in range(group.width)
    }
    out[f"{group.name}@run_start"] = np.concatenate([np.zeros(0, np.int64), *starts]).astype(
        np.int32
    )
    out[f"{group.name}@run_length"] = np.concatenate([np.zeros(0, np.int64), *lengths]).astype(
        np.int32
    )
    out[f"{group.name}@run_offsets"] = _offsets(counts)
    return out


def _nbytes(arrays: Arrays) -> int:
    return sum(int(a.nbytes) for a in arrays.values())


def encode_group(
    group: MapGroup,
    samples: Sequence[AgentSample],
    frames: NDArray[np.float64],
    contexts: Sequence[SceneContext | None] | None,
) -> Arrays:
    """A group's columns: world referenced when every row is found and that is smaller."""
    if contexts is None or not samples:
        return _encode_inline(group, samples)
    world = _encode_world(group, samples, frames, contexts)
    rows = sum(group.count(s) for s in samples)
    inline_nbytes = 4 * group.width * rows + 8 * (len(samples) + 1)  # as _encode_inline's
    if world is None or _nbytes(world) >= inline_nbytes:
        return _encode_inline(group, samples)
    return world


def _zero_outside(values: NDArray[Any], mask: NDArray[np.bool_]) -> bool:
    """True when every entry of ``values`` outside ``mask`` (leading axes) is ``+0.0``."""
    outside = values[~mask]
    return not outside.size or not bool(outside.view(np.uint8).any())


def _encode_fixed(samples: Sequence[AgentSample], config: SampleConfig) -> Arrays:
    """Fixed-size and pose fields (not those of a map group), each with its narrowest codec."""
    in_group = GROUP_OF_FIELD
    stacked: Arrays = {}
    for f in schema.fields_of_kind("fixed", "pose"):
        dtype = np.dtype(f.dtype)
        shape = schema.resolve_shape(f, config)
        values = [np.asarray(getattr(s, f.name), dtype=dtype) for s in samples]
        stacked[f.name] = np.stack(values) if values else np.zeros((0, *shape), dtype=dtype)
    out: Arrays = {}
    for f in schema.fields_of_kind("fixed", "pose"):
        value = stacked[f.name]
        out[f"{f.name}@shape"] = np.asarray(value.shape[1:], dtype=np.int64)
        mask = stacked.get(MASKED_BY.get(f.name, ""))
        if f.name in in_group:
            continue
        if f.kind == "pose":
            out[f.name] = value
        elif value.dtype == np.bool_:
            out[f"{f.name}@bits"] = np.packbits(
                value.reshape(len(value), math.prod(value.shape[1:])), axis=1
            )
        elif value.dtype.kind == "i" and bits_equal(
            value.astype(np.int8).astype(value.dtype), value
        ):
            out[f"{f.name}@int8"] = value.astype(np.int8)
        elif mask is not None and _zero_outside(value, mask):
            out[f"{f.name}@masked"] = value[mask]
            counts = mask.reshape(len(mask), math.prod(mask.shape[1:])).sum(1)
            out[f"{MASKED_BY[f.name]}@offsets"] = _offsets(counts.tolist())
        else:
            out[f.name] = value
    return out


def _encode_run_ids(samples: Sequence[AgentSample]) -> Arrays:
    """``centerline_polyline`` as packed run-start flags, or plain when not runs from 0."""
    flags = []
    for s in samples:
        ids = np.asarray(s.centerline_polyline, dtype=np.int64)
        step = np.diff(ids)
        if len(ids) and (ids[0] != 0 or not bool(np.all((step == 0) | (step == 1)))):
            return {"centerline_polyline": np.concatenate([s.centerline_polyline for s in samples])}
        flags.append(np.concatenate([[True], step == 1]) if len(ids) else np.zeros(0, bool))
    joined = np.concatenate([np.zeros(0, bool), *flags])
    return {"centerline_polyline@starts": np.packbits(joined)}


def encode_columns(
    samples: Sequence[AgentSample],
    config: SampleConfig,
    contexts: Sequence[SceneContext | None] | None = None,
    inline: frozenset[str] = frozenset(),
) -> Arrays:
    """The compact columns of the fixed, pose and ragged fields of a shard's samples.

    Args:
        samples: the shard's samples.
        config: the settings they were cut with (fixed shapes of an empty shard).
        contexts: each sample's scene context (the one it was cut from) for world-referenced
            map rows; None stores every map group inline.
        inline: map groups to store inline whatever their contexts.
    """
    out = _encode_fixed(samples, config)
    out.update(_encode_run_ids(samples))
    frames = frame_parameters(out["origin"], out["yaw"])
    out["frame@rotation"] = frames[:, 4:8].reshape(-1, 2, 2)
    out["frame@translation"] = frames[:, 8:10]
    for group in MAP_GROUPS:
        use = None if group.name in inline else contexts
        out.update(encode_group(group, samples, frames, use))
    return out
