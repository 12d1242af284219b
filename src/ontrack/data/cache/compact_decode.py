"""The loader's side of the compact shard columns (:mod:`~ontrack.data.cache.compact`).

:func:`decode_columns` restores the fixed, pose and ragged fields of a batch of a shard's
samples at once, through the compiled loops of ``_kernels`` (map rows moved into each sample's
agent frame, masked fields and packed masks put in place).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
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


def _expand_runs(starts: NDArray[Any], lengths: NDArray[Any]) -> NDArray[np.int64]:
    """The indices that runs ``(starts, lengths)`` cover, in order (the writer's runs undone)."""
    lengths = lengths.astype(np.int64)
    total = int(lengths.sum())
    before = np.cumsum(lengths) - lengths
    index: NDArray[np.int64] = np.repeat(starts.astype(np.int64) - before, lengths)
    return index + np.arange(total)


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
        if f.name in GROUP_OF_FIELD:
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
