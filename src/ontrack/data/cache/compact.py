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
import itertools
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
        count: the number of the sample's rows (``len(rows(sample))``, without building them).
    """

    name: str
    width: int
    kind: int
    fields: tuple[str, ...]
    rows: Callable[[AgentSample], NDArray[np.float32]]
    world: Callable[[SceneContext], NDArray[np.float64] | None]
    count: Callable[[AgentSample], int]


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
        lambda s: int(np.count_nonzero(s.polyline_valid)),
    ),
    MapGroup(
        "centerline",
        3,
        _kernels.CENTERLINE,
        ("centerline_points", "centerline_yaw"),
        _centerline_rows,
        lambda ctx: np.concatenate([ctx.centerline_xy, ctx.centerline_yaw[:, None]], axis=1),
        lambda s: len(s.centerline_points),
    ),
    MapGroup(
        "area",
        8,
        _kernels.AREA,
        ("area_edges",),
        lambda s: np.asarray(s.area_edges, dtype=np.float32).reshape(-1, 8),
        _area_world,
        lambda s: len(s.area_edges),
    ),
)


#: Field name -> its map group, for the fields a group stores.
_GROUP_OF_FIELD = {name: g for g in MAP_GROUPS for name in g.fields}


def bits_equal(a: Any, b: Any) -> bool:
    """Same dtype, shape and bytes (so ``-0.0 != 0.0``, as a model would see no difference)."""
    x, y = np.asarray(a), np.asarray(b)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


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
    one = np.zeros(1, np.int64)
    runs = (one, np.array([len(near)]), one)
    moved = np.empty((len(near), group.width), np.float32)
    _kernels.move_rows(world.rows[near], runs, frame, group.kind, (moved[:, :2], moved[:, 2:]))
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
    in_group = _GROUP_OF_FIELD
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


#: Fixed and pose fields, masks before the fields they mask.
_FIXED_MASKS_FIRST = tuple(
    sorted(schema.fields_of_kind("fixed", "pose"), key=lambda f: f.name in MASKED_BY)
)


def _unmask(
    mask: NDArray[np.bool_],
    lo: NDArray[np.int64],
    hi: NDArray[np.int64],
    values: NDArray[Any],
    shape: tuple[int, ...],
) -> NDArray[Any]:
    """The ``shape`` array (``mask.shape`` + trailing axes) with ``values`` where ``mask`` is set.

    Sample ``k``'s values are ``values[lo[k]:hi[k]]``, in row-major order; the rest is ``+0.0``.
    """
    out = np.zeros(shape, dtype=values.dtype)
    flat = mask.reshape(len(mask), math.prod(mask.shape[1:]))
    width = math.prod(shape[mask.ndim :])
    packed = values.reshape(len(values), width)
    _kernels.scatter_masked(flat, lo, hi, packed, out.reshape(flat.size, width))
    return out


def _decode_fixed(arrays: Arrays, rows: NDArray[np.int64]) -> Arrays:
    """Fixed-size and pose fields of the samples ``rows`` (not a map group's), ``(b, ...)``."""
    out: Arrays = {}
    for f in _FIXED_MASKS_FIRST:
        if f.name in arrays:
            out[f.name] = arrays[f.name][rows]
            continue
        if f.name in _GROUP_OF_FIELD:
            continue
        shape = (len(rows), *arrays[f"{f.name}@shape"].tolist())
        if f"{f.name}@bits" in arrays:
            bits = _kernels.unpack_rows(arrays[f"{f.name}@bits"], rows, math.prod(shape[1:]))
            out[f.name] = bits.reshape(shape)
        elif f"{f.name}@int8" in arrays:
            out[f.name] = arrays[f"{f.name}@int8"][rows].astype(f.dtype)
        elif f"{f.name}@masked" in arrays:
            mask = MASKED_BY[f.name]
            offsets = arrays[f"{mask}@offsets"]
            values = arrays[f"{f.name}@masked"]
            out[f.name] = _unmask(out[mask], offsets[rows], offsets[rows + 1], values, shape)
        else:
            raise KeyError(f"shard has no column for field {f.name!r}")
    return out


def _decode_run_ids(arrays: Arrays, rows: NDArray[np.int64]) -> NDArray[np.int64]:
    """``centerline_polyline`` of the samples, concatenated."""
    offsets = arrays["centerline_offsets"]
    if "centerline_polyline" in arrays:
        index, _ = _ranges(offsets, rows)
        return np.array(arrays["centerline_polyline"][index])
    first = offsets[rows]
    return _kernels.run_ids(arrays["centerline_polyline@starts"], first, offsets[rows + 1] - first)


def _world_table(arrays: Arrays, group: MapGroup) -> NDArray[np.float64]:
    """The shard's world rows of a group as one float64 table (memoised in ``arrays``)."""
    key = f"{group.name}@table"
    if key not in arrays:
        columns = [arrays[f"{group.name}@world{j}"] for j in range(group.width)]
        arrays[key] = np.stack(columns, axis=1).astype(np.float64)
    return arrays[key]


def _group_runs(
    group: MapGroup, arrays: Arrays, rows: NDArray[np.int64]
) -> tuple[NDArray[Any], tuple[NDArray[Any], NDArray[Any], NDArray[Any]], int, NDArray[np.int64]]:
    """What :func:`~._kernels.move_rows` needs for a group's rows of the samples ``rows``.

    Returns:
        ``(table, runs, kind, counts)``: the stored rows, the runs of them in sample order,
        the row kind (:data:`~._kernels.COPY` for inline rows) and each sample's row count.
    """
    name = group.name
    if f"{name}@inline" in arrays:
        offsets = arrays[f"{name}@inline_offsets"]
        first = offsets[rows]
        counts = offsets[rows + 1] - first
        runs = (first, counts, np.arange(len(rows)))
        return arrays[f"{name}@inline"], runs, _kernels.COPY, counts
    index, run_counts = _ranges(arrays[f"{name}@run_offsets"], rows)
    lengths = arrays[f"{name}@run_length"][index]
    sample = np.repeat(np.arange(len(rows)), run_counts)
    bounds = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
    counts = np.diff(bounds[np.concatenate([[0], np.cumsum(run_counts)])])
    runs = (arrays[f"{name}@run_start"][index], lengths, sample)
    return _world_table(arrays, group), runs, group.kind, counts


def _group_rows(
    group: MapGroup, arrays: Arrays, rows: NDArray[np.int64], frames: NDArray[np.float64]
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """The agent-frame rows ``(n, width)`` of a group of the samples, and their counts."""
    table, runs, kind, counts = _group_runs(group, arrays, rows)
    moved = np.empty((int(counts.sum()), group.width), np.float32)
    _kernels.move_rows(table, runs, frames, kind, (moved[:, :2], moved[:, 2:]))
    return moved, counts


def _split(values: NDArray[Any], counts: NDArray[np.int64]) -> list[NDArray[Any]]:
    """``values`` cut into consecutive pieces of ``counts`` rows (views)."""
    bounds = np.concatenate([[0], np.cumsum(counts)]).tolist()
    return [values[lo:hi] for lo, hi in itertools.pairwise(bounds)]


def _decode_polylines(
    arrays: Arrays, rows: NDArray[np.int64], frames: NDArray[np.float64], fixed: Arrays
) -> None:
    """Add ``polyline_position`` and ``polyline_direction`` (zero where not valid) to ``fixed``.

    The rows are moved straight to their places (the valid entries, in order).
    """
    valid = fixed["polyline_valid"]
    table, runs, kind, counts = _group_runs(MAP_GROUPS[0], arrays, rows)
    flat = valid.reshape(len(valid), math.prod(valid.shape[1:]))
    if not np.array_equal(counts, flat.sum(axis=1)):
        raise ValueError("shard: polyline rows do not match polyline_valid")
    position = np.zeros((*valid.shape, 2), np.float32)
    direction = np.zeros((*valid.shape, 2), np.float32)
    out = (position.reshape(flat.size, 2), direction.reshape(flat.size, 2))
    _kernels.move_rows(table, runs, frames, kind, out, flat)
    fixed["polyline_position"], fixed["polyline_direction"] = position, direction


def decode_columns(arrays: Arrays, rows: Sequence[int]) -> list[dict[str, Any]]:
    """The fixed, pose and ragged fields of the samples ``rows`` of :func:`encode_columns`.

    Each field is decoded for all the samples at once, into one array; a sample's values are
    views of it.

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
    _decode_polylines(arrays, index, frames, fixed)
    table, runs, kind, line_counts = _group_runs(MAP_GROUPS[1], arrays, index)
    lines = int(line_counts.sum())
    points, heading = np.empty((lines, 2), np.float32), np.empty((lines, 1), np.float32)
    _kernels.move_rows(table, runs, frames, kind, (points, heading))
    edges, edge_counts = _group_rows(MAP_GROUPS[2], arrays, index, frames)
    ragged = {
        "centerline_points": _split(points, line_counts),
        "centerline_yaw": _split(heading.reshape(-1), line_counts),
        "centerline_polyline": _split(_decode_run_ids(arrays, index), line_counts),
        "area_edges": _split(edges.reshape(-1, 4, 2), edge_counts),
    }
    yaws = fixed.pop("yaw").tolist()
    out: list[dict[str, Any]] = []
    for k, yaw in enumerate(yaws):
        values: dict[str, Any] = {name: value[k] for name, value in fixed.items()}
        values["yaw"] = yaw
        values.update((name, parts[k]) for name, parts in ragged.items())
        out.append(values)
    return out
