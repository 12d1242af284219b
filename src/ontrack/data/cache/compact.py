"""The compact shard columns (format 5): exact codecs of the per-sample fields.

Every codec restores the sample bit for bit; the writer decodes each sample again and falls back
to a plainer codec for a column where anything differs (see :func:`encode_shard`). Codecs:

- **bits**: boolean fields as ``np.packbits`` rows (``<name>@bits``).
- **int8**: integer fields whose values fit, restored to the schema's dtype (``<name>@int8``).
- **masked**: floating fields whose entries outside their mask (:data:`MASKED_BY`) are all
  ``+0.0``: only the entries inside are kept, in row-major order (``<name>@masked``, offsets
  ``<mask>@offsets``).
- **map rows, world referenced**: the map pieces of a sample (:data:`MAP_GROUPS`: its polyline
  points, centreline points, map boundary edges) are rows of its scene's world-frame map
  (:class:`~ontrack.data.samples.SceneContext`), cut and moved into the agent frame. Samples of
  one recording share most of them, so the shard stores each world row once (``<group>@world<j>``
  columns, float32 where that is exact, else float64) and each sample runs of row indices
  (``<group>@run_start``, ``@run_length``, ``@run_offsets``); loading applies the sample's
  agent-frame transform, the one extraction applies (in float64, then rounded to float32).
- **map rows, inline**: the agent-frame rows themselves (``<group>@inline``, offsets), chosen
  per shard and group when it is smaller (a scene with a single sample shares nothing) or when
  some sample has no context or a row not found in its context.
- **run ids**: ``centerline_polyline`` (runs numbered from 0) as the packed flags of run starts.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ontrack.data import schema
from ontrack.data.cache import _kernels
from ontrack.data.samples import AgentSample, SampleConfig, SceneContext
from ontrack.geometry.frames import agent_frame_transform

Arrays = dict[str, NDArray[Any]]

#: Floating field -> the boolean field outside of which its entries are zero.
MASKED_BY = {
    "agent_position": "agent_valid",
    "agent_heading": "agent_valid",
    "agent_velocity": "agent_valid",
    "future": "future_valid",
    "polyline_position": "polyline_valid",
    "polyline_direction": "polyline_valid",
}


def frame_parameters(
    origin: NDArray[np.float64],
    yaw: NDArray[np.float64],
    rotation: NDArray[np.float64] | None = None,
    translation: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The ``(b, 11)`` agent-frame parameters of samples, as extraction applies them.

    Columns (:mod:`._kernels`): the origin, ``math.cos(yaw)``, ``math.sin(yaw)`` (the scalars
    of :func:`~ontrack.geometry.frames.rotate`), then the rotation and translation of
    :func:`~ontrack.geometry.frames.agent_frame_transform` (torch's sines and cosines, which
    the map boundary's transform uses; computed here when None: the shard stores them, since
    they may differ from ``math``'s in the last bit), then the yaw.

    Args:
        origin: ``(b, 2)`` world origins.
        yaw: ``(b,)`` headings, radians.
        rotation: ``(b, 2, 2)``, or None.
        translation: ``(b, 2)``, or None.
    """
    origin = np.asarray(origin, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    if rotation is None or translation is None:
        r, t = agent_frame_transform(torch.as_tensor(origin), torch.as_tensor(yaw))
        rotation, translation = r.numpy(), t.numpy()
    trig = np.array([[math.cos(y), math.sin(y)] for y in yaw.tolist()], dtype=np.float64)
    parts = [origin, trig.reshape(-1, 2), rotation.reshape(-1, 4), translation.reshape(-1, 2)]
    return np.concatenate([*parts, yaw[:, None]], axis=1)


@dataclass(frozen=True)
class MapGroup:
    """Map rows of a sample that are world rows of its scene context moved to the agent frame.

    Attributes:
        name: the group's column prefix.
        width: float32 values per row.
        kind: its :mod:`._kernels` row kind (the transform extraction applies to it).
        fields: the sample's fields the rows hold (stored by the group, not by field codecs).
        rows: the sample's agent-frame rows ``(n, width)`` float32.
        world: the context's world-frame rows ``(m, width)`` float64, None without any.
    """

    name: str
    width: int
    kind: int
    fields: tuple[str, ...]
    rows: Callable[[AgentSample], NDArray[np.float32]]
    world: Callable[[SceneContext], NDArray[np.float64] | None]


def _polyline_rows(s: AgentSample) -> NDArray[np.float32]:
    valid = s.polyline_valid
    return np.concatenate([s.polyline_position[valid], s.polyline_direction[valid]], axis=1)


def _centerline_rows(s: AgentSample) -> NDArray[np.float32]:
    return np.concatenate([s.centerline_points, s.centerline_yaw[:, None]], axis=1)


def _area_world(ctx: SceneContext) -> NDArray[np.float64] | None:
    return None if ctx.area is None else ctx.area.edge_arrays(0).reshape(-1, 8)


#: The map groups, in column order (as crop_polylines, crop_centerlines and crop_area_edges
#: move them: points by ``rotate(xy - origin, yaw)``, directions by ``rotate``, headings by
#: ``wrap_angle(heading - yaw)``, edges by the boundary's own transform).
MAP_GROUPS: tuple[MapGroup, ...] = (
    MapGroup(
        "polyline",
        4,
        _kernels.POLYLINE,
        ("polyline_position", "polyline_direction"),
        _polyline_rows,
        lambda ctx: np.concatenate([ctx.poly_xy, ctx.poly_dir], axis=1),
    ),
    MapGroup(
        "centerline",
        3,
        _kernels.CENTERLINE,
        ("centerline_points", "centerline_yaw"),
        _centerline_rows,
        lambda ctx: np.concatenate([ctx.centerline_xy, ctx.centerline_yaw[:, None]], axis=1),
    ),
    MapGroup(
        "area",
        8,
        _kernels.AREA,
        ("area_edges",),
        lambda s: np.asarray(s.area_edges, dtype=np.float32).reshape(-1, 8),
        _area_world,
    ),
)


def _group_of_field() -> dict[str, MapGroup]:
    return {name: g for g in MAP_GROUPS for name in g.fields}


def bits_equal(a: Any, b: Any) -> bool:
    """Same dtype, shape and bytes (so ``-0.0 != 0.0``, as a model would see no difference)."""
    x, y = np.asarray(a), np.asarray(b)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def _row_keys(rows: NDArray[Any]) -> NDArray[Any]:
    """Each float32 row as one opaque bytes value (sortable, compared bit for bit)."""
    r = np.ascontiguousarray(rows, dtype=np.float32)
    return r.view(np.dtype((np.void, 4 * r.shape[1]))).ravel()


def match_rows(
    group: MapGroup,
    sample: AgentSample,
    frame: NDArray[np.float64],
    world: NDArray[np.float64] | None,
) -> NDArray[np.int64] | None:
    """The world row behind each of a sample's map rows, or None when one has none.

    A world row matches when :func:`~ontrack.data.cache._kernels.move_rows` (the loader's
    transform) moves it to exactly the sample's row. Only
    world rows whose first point lies within the sample's farthest first point (+1 m) of its
    origin are tried (every row's first point is a point of the map piece, the same distance
    away in both frames).

    Args:
        group: the group.
        sample: the sample.
        frame: ``(1, 11)`` its :func:`frame_parameters`.
        world: its context's world rows of the group.
    """
    rows = group.rows(sample)
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    if world is None or len(world) == 0:
        return None
    reach = float(np.hypot(rows[:, 0], rows[:, 1]).max()) + 1.0
    d = world[:, :2] - frame[0, :2]
    near = np.flatnonzero(d[:, 0] ** 2 + d[:, 1] ** 2 <= reach * reach)
    if len(near) == 0:
        return None
    one = np.zeros(1, np.int64)
    runs = (one, np.array([len(near)]), one)
    head, tail = _kernels.move_rows(world[near], runs, frame, group.kind)
    candidates = _row_keys(np.concatenate([head, tail], axis=1))
    order = np.argsort(candidates, kind="stable")
    ordered = candidates[order]
    keys = _row_keys(rows)
    at = np.minimum(np.searchsorted(ordered, keys), len(ordered) - 1)
    if not bool(np.all(ordered[at] == keys)):
        return None
    found: NDArray[np.int64] = near[order[at]]
    return found


def _runs(index: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(starts, lengths)`` of the runs of consecutive values of ``index``."""
    if len(index) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    brk = np.flatnonzero(np.diff(index) != 1) + 1
    starts = np.concatenate([[0], brk])
    lengths = np.diff(np.concatenate([starts, [len(index)]]))
    return index[starts], lengths


def _expand_runs(starts: NDArray[Any], lengths: NDArray[Any]) -> NDArray[np.int64]:
    """Inverse of :func:`_runs`."""
    lengths = lengths.astype(np.int64)
    total = int(lengths.sum())
    before = np.cumsum(lengths) - lengths
    index: NDArray[np.int64] = np.repeat(starts.astype(np.int64) - before, lengths)
    return index + np.arange(total)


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
    world_of: dict[int, tuple[bytes, NDArray[np.float64] | None]] = {}
    per_sample: list[tuple[bytes, NDArray[np.int64]]] = []
    for k, (s, ctx) in enumerate(zip(samples, contexts, strict=True)):
        frame = frames[k : k + 1]
        if ctx is None:
            return None
        if id(ctx) not in world_of:
            world = group.world(ctx)
            digest = b"" if world is None else hashlib.blake2b(world.tobytes()).digest()
            world_of[id(ctx)] = (digest, world)
        digest, world = world_of[id(ctx)]
        index = match_rows(group, s, frame, world)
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
        world = worlds[digest]
        if len(rows):
            assert world is not None
            tables.append(world[rows])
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
    inline = _encode_inline(group, samples)
    if contexts is None or not samples:
        return inline
    world = _encode_world(group, samples, frames, contexts)
    if world is None or _nbytes(world) >= _nbytes(inline):
        return inline
    return world


def _zero_outside(values: NDArray[Any], mask: NDArray[np.bool_]) -> bool:
    """True when every entry of ``values`` outside ``mask`` (leading axes) is ``+0.0``."""
    outside = values[~mask]
    return not outside.size or not bool(outside.view(np.uint8).any())


def _encode_fixed(samples: Sequence[AgentSample], config: SampleConfig) -> Arrays:
    """Fixed-size and pose fields (not those of a map group), each with its narrowest codec."""
    in_group = _group_of_field()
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


def _ranges(offsets: NDArray[Any], rows: NDArray[np.int64]) -> tuple[NDArray[np.int64], Any]:
    """Indices of the entries of the given samples (``offsets`` ``B + 1``), and their counts."""
    lo = offsets[rows].astype(np.int64)
    counts = offsets[rows + 1].astype(np.int64) - lo
    return _expand_runs(lo, counts), counts


def _decode_fixed(arrays: Arrays, rows: NDArray[np.int64]) -> Arrays:
    """Fixed-size and pose fields of the samples ``rows``, stacked ``(b, ...)``."""
    out: Arrays = {}
    for f in _FIXED_MASKS_FIRST:
        if f.name in arrays:
            out[f.name] = arrays[f.name][rows]
            continue
        if f.name in _group_of_field():
            continue
        shape = (len(rows), *(int(n) for n in arrays[f"{f.name}@shape"]))
        if f"{f.name}@bits" in arrays:
            count = math.prod(shape[1:])
            bits = np.unpackbits(arrays[f"{f.name}@bits"][rows], axis=1, count=count)
            out[f.name] = bits.astype(bool).reshape(shape)
        elif f"{f.name}@int8" in arrays:
            out[f.name] = arrays[f"{f.name}@int8"][rows].astype(f.dtype)
        elif f"{f.name}@masked" in arrays:
            mask = MASKED_BY[f.name]
            index, _ = _ranges(arrays[f"{mask}@offsets"], rows)
            value = np.zeros(shape, dtype=f.dtype)
            value[out[mask]] = arrays[f"{f.name}@masked"][index]
            out[f.name] = value
        else:
            raise KeyError(f"shard has no column for field {f.name!r}")
    return out


_FIXED_MASKS_FIRST = tuple(
    sorted(schema.fields_of_kind("fixed", "pose"), key=lambda f: f.name in MASKED_BY)
)


def _decode_run_ids(arrays: Arrays, rows: NDArray[np.int64]) -> NDArray[np.int64]:
    """``centerline_polyline`` of the samples, concatenated."""
    offsets = arrays["centerline_offsets"]
    if "centerline_polyline" in arrays:
        index, _ = _ranges(offsets, rows)
        return np.array(arrays["centerline_polyline"][index])
    first = offsets[rows]
    ids: NDArray[np.int64] = _kernels.run_ids(
        arrays["centerline_polyline@starts"], first, offsets[rows + 1] - first
    )
    return ids


def _world_table(arrays: Arrays, group: MapGroup) -> NDArray[np.float64]:
    """The shard's world rows of a group as one float64 table (memoised in ``arrays``)."""
    key = f"{group.name}@table"
    if key not in arrays:
        columns = [arrays[f"{group.name}@world{j}"] for j in range(group.width)]
        arrays[key] = np.stack(columns, axis=1).astype(np.float64)
    return arrays[key]


def _group_rows(
    group: MapGroup,
    arrays: Arrays,
    rows: NDArray[np.int64],
    frames: NDArray[np.float64],
    out: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None,
    dest: NDArray[np.int64] | None = None,
) -> tuple[tuple[NDArray[np.float32], NDArray[np.float32]], NDArray[np.int64]]:
    """The agent-frame rows of a group of the samples and their counts per sample.

    The rows' first two columns and the others go to rows ``dest`` of ``out`` when given,
    else to new arrays, in order.
    """
    name = group.name
    if f"{name}@inline" in arrays:
        offsets = arrays[f"{name}@inline_offsets"]
        first = offsets[rows]
        counts = offsets[rows + 1] - first
        return _kernels.copy_rows(arrays[f"{name}@inline"], (first, counts), out, dest), counts
    runs, run_counts = _ranges(arrays[f"{name}@run_offsets"], rows)
    lengths = arrays[f"{name}@run_length"][runs]
    sample = np.repeat(np.arange(len(rows)), run_counts)
    bounds = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
    counts = np.diff(bounds[np.concatenate([[0], np.cumsum(run_counts)])])
    runs_of = (arrays[f"{name}@run_start"][runs], lengths, sample)
    table = _world_table(arrays, group)
    return _kernels.move_rows(table, runs_of, frames, group.kind, out, dest), counts


def _split(values: NDArray[Any], counts: NDArray[np.int64]) -> list[NDArray[Any]]:
    return np.split(values, np.cumsum(counts)[:-1]) if len(counts) else []


def decode_columns(arrays: Arrays, rows: Sequence[int]) -> list[dict[str, Any]]:
    """The fixed, pose and ragged fields of the samples ``rows`` of :func:`encode_columns`.

    Returns:
        One dict per sample, field name -> value (arrays; a shape-``()`` pose a float).
    """
    index = np.asarray(rows, dtype=np.int64)
    fixed = _decode_fixed(arrays, index)
    frames = frame_parameters(
        fixed["origin"],
        fixed["yaw"],
        arrays["frame@rotation"][index],
        arrays["frame@translation"][index],
    )
    valid = fixed["polyline_valid"]
    slots = (np.zeros((valid.size, 2), np.float32), np.zeros((valid.size, 2), np.float32))
    _group_rows(MAP_GROUPS[0], arrays, index, frames, slots, np.flatnonzero(valid))
    fixed["polyline_position"] = slots[0].reshape(*valid.shape, 2)
    fixed["polyline_direction"] = slots[1].reshape(*valid.shape, 2)
    (points, heading), line_counts = _group_rows(MAP_GROUPS[1], arrays, index, frames)
    (start, rest), edge_counts = _group_rows(MAP_GROUPS[2], arrays, index, frames)
    ragged = {
        "centerline_points": _split(np.ascontiguousarray(points), line_counts),
        "centerline_yaw": _split(np.ascontiguousarray(heading).reshape(-1), line_counts),
        "centerline_polyline": _split(_decode_run_ids(arrays, index), line_counts),
        "area_edges": _split(np.concatenate([start, rest], axis=1).reshape(-1, 4, 2), edge_counts),
    }
    out: list[dict[str, Any]] = []
    for k in range(len(index)):
        values: dict[str, Any] = {name: value[k] for name, value in fixed.items()}
        values["yaw"] = float(values["yaw"])
        values.update((name, parts[k]) for name, parts in ragged.items())
        out.append(values)
    return out
