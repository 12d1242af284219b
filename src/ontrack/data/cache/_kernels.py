"""Compiled loops of the cache loader (numba): map rows, masked fields, packed masks.

Each writes a batch's values straight to their final arrays, one pass, no temporaries:
:func:`move_rows` moves world-frame map rows into their samples' agent frames (for polylines,
to the places their validity mask marks), :func:`scatter_masked` puts the packed entries of a
masked field in place, :func:`unpack_rows` unpacks mask bits. The arithmetic is
extraction's, operation for operation in float64 (numba contracts no multiply-add unless asked
to), then rounded to float32; the cache writer decodes every sample through these loops and
compares it with the extracted one bit for bit, so a difference could only cost size, never
correctness.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

#: Columns of the per-sample frame parameters
#: (:func:`~ontrack.data.cache.compact.frame_parameters`).
OX, OY, COS, SIN, R00, R01, R10, R11, TX, TY, YAW = range(11)
#: Row kinds: polyline points (x, y, dx, dy), centreline points (x, y, heading), map boundary
#: edges (start, end, start normal, end normal), and agent-frame rows copied as they are.
POLYLINE, CENTERLINE, AREA, COPY = range(4)


@numba.njit(cache=True, inline="always")
def _wrap_angle(a: float) -> float:  # pragma: no cover - compiled
    # geometry.frames.wrap_angle, pi - mod(pi - a, 2 pi), with numpy's float remainder
    # (fmod, then moved to the divisor's sign; a zero remainder takes the divisor's sign);
    # fmod(x, 2 pi) is x itself when |x| < 2 pi (exact by definition), the usual case, and
    # the call costs more than the rest of the row
    two_pi = 2.0 * math.pi
    m = math.pi - a
    if not -two_pi < m < two_pi:
        m = np.fmod(m, two_pi)
    if m != 0.0:
        if m < 0.0:
            m += two_pi
    else:
        m = math.copysign(0.0, two_pi)
    out: float = math.pi - m
    return out


@numba.njit(cache=True)
def _move_centerlines(
    table: Any, run_start: Any, run_length: Any, run_sample: Any, frames: Any, head: Any, tail: Any
) -> None:  # pragma: no cover - compiled
    # crop_centerlines: rotate(xy - origin, yaw) with math's cos and sin, then
    # wrap_angle(heading - yaw); rows consecutive. One loop per kind, without branches on
    # the kind or the destination: three times faster than a shared one
    at = 0
    for r in range(len(run_length)):
        frame = frames[run_sample[r]]
        c, s, ox, oy, yaw = frame[COS], frame[SIN], frame[OX], frame[OY], frame[YAW]
        lo = run_start[r]
        for i in range(run_length[r]):
            row = table[lo + i]
            dx = row[0] - ox
            dy = row[1] - oy
            head[at + i, 0] = c * dx + s * dy
            head[at + i, 1] = -s * dx + c * dy
            tail[at + i, 0] = _wrap_angle(row[2] - yaw)
        at += run_length[r]


@numba.njit(cache=True)
def _move_edges(
    table: Any, run_start: Any, run_length: Any, run_sample: Any, frames: Any, head: Any, tail: Any
) -> None:  # pragma: no cover - compiled
    # the boundary's own transform: points by x R^T + t, normals by x R^T; rows consecutive
    at = 0
    for r in range(len(run_length)):
        frame = frames[run_sample[r]]
        r00, r01, r10, r11 = frame[R00], frame[R01], frame[R10], frame[R11]
        tx, ty = frame[TX], frame[TY]
        lo = run_start[r]
        for i in range(run_length[r]):
            row = table[lo + i]
            j = at + i
            head[j, 0] = (row[0] * r00 + row[1] * r01) + tx
            head[j, 1] = (row[0] * r10 + row[1] * r11) + ty
            tail[j, 0] = (row[2] * r00 + row[3] * r01) + tx
            tail[j, 1] = (row[2] * r10 + row[3] * r11) + ty
            tail[j, 2] = row[4] * r00 + row[5] * r01
            tail[j, 3] = row[4] * r10 + row[5] * r11
            tail[j, 4] = row[6] * r00 + row[7] * r01
            tail[j, 5] = row[6] * r10 + row[7] * r11
        at += run_length[r]


@numba.njit(cache=True, inline="always")
def _next_slot(mask: Any, slot: int, end: int) -> int:  # pragma: no cover - compiled
    # the first set entry of mask[slot:end], or end
    while slot < end and not mask[slot]:
        slot += 1
    return slot


@numba.njit(cache=True)
def _move_polylines(
    table: Any,
    run_start: Any,
    run_length: Any,
    run_sample: Any,
    frames: Any,
    mask: Any,
    slots: Any,
    head: Any,
    tail: Any,
) -> bool:  # pragma: no cover - compiled
    # crop_polylines: points by rotate(xy - origin, yaw), directions by rotate (math's cos
    # and sin); sample k's rows to the set entries of mask[slots[k]:slots[k + 1]], in order
    k, slot, end = -1, 0, 0
    for r in range(len(run_length)):
        if run_sample[r] != k:
            k = run_sample[r]
            slot, end = slots[k], slots[k + 1]
        frame = frames[k]
        c, s, ox, oy = frame[COS], frame[SIN], frame[OX], frame[OY]
        for i in range(run_start[r], run_start[r] + run_length[r]):
            slot = _next_slot(mask, slot, end)
            if slot == end:
                return False
            dx = table[i, 0] - ox
            dy = table[i, 1] - oy
            head[slot, 0] = c * dx + s * dy
            head[slot, 1] = -s * dx + c * dy
            u, v = table[i, 2], table[i, 3]
            tail[slot, 0] = c * u + s * v
            tail[slot, 1] = -s * u + c * v
            slot += 1
    return True


@numba.njit(cache=True)
def _copy_rows(
    table: Any,
    run_start: Any,
    run_length: Any,
    run_sample: Any,
    mask: Any,
    slots: Any,
    head: Any,
    tail: Any,
) -> bool:  # pragma: no cover - compiled
    # agent-frame rows as they are, placed as by _move_polylines
    k, slot, end = -1, 0, 0
    for r in range(len(run_length)):
        if run_sample[r] != k:
            k = run_sample[r]
            slot, end = slots[k], slots[k + 1]
        for i in range(run_start[r], run_start[r] + run_length[r]):
            slot = _next_slot(mask, slot, end)
            if slot == end:
                return False
            head[slot, 0] = table[i, 0]
            head[slot, 1] = table[i, 1]
            for q in range(2, table.shape[1]):
                tail[slot, q - 2] = table[i, q]
            slot += 1
    return True


def move_rows(
    table: NDArray[Any],
    runs: tuple[NDArray[Any], NDArray[Any], NDArray[Any]],
    frames: NDArray[np.float64],
    kind: int,
    out: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None,
    mask: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Rows ``table[start : start + length]`` of each run, moved into its sample's frame.

    Args:
        table: ``(R, width)`` world rows, float64 (:data:`COPY`: the agent-frame rows, float32).
        runs: ``(start, length, sample)`` per run: its first row, row count and sample (row
            of ``frames``; a sample's runs are consecutive, samples in order).
        frames: ``(b, 11)`` frame parameters (:data:`OX` ... :data:`YAW`).
        kind: :data:`POLYLINE`, :data:`CENTERLINE`, :data:`AREA` or :data:`COPY`.
        out: float32 ``(M, 2)`` and ``(M, width - 2)`` (any strides: views of one
            ``(M, width)`` array give whole rows) to write the first two and the other
            columns into; new ``(n, ...)`` arrays when None.
        mask: :data:`POLYLINE` and :data:`COPY` only: ``(b, P)`` bool: sample ``k``'s rows go,
            in order, to rows ``k * P + p`` of ``out`` for the entries ``p`` its mask sets
            (``M = b * P``; the others are left as they are); None: the ``n = sum(length)``
            rows go to rows ``0 .. n - 1``.

    Returns:
        ``out``.

    Raises:
        ValueError: when a run lies outside ``table``, or the rows do not fit ``out`` (or
            a sample has more rows than its mask sets).
    """
    start, length, sample = (np.ascontiguousarray(a, dtype=np.int64) for a in runs)
    n = int(length.sum())
    if out is None:
        out = (np.empty((n, 2), np.float32), np.empty((n, table.shape[1] - 2), np.float32))
    room = n if mask is None else mask.size
    if len(out[0]) != room or len(out[1]) != room or not _within(start, length, len(table)):
        raise ValueError(f"move_rows: runs outside the {len(table)} rows or the output")
    if kind in (CENTERLINE, AREA):
        if mask is not None:
            raise ValueError("move_rows: centreline and boundary rows take no mask")
        mover = _move_centerlines if kind == CENTERLINE else _move_edges
        mover(table, start, length, sample, frames, *out)
        return out
    if mask is None:  # every slot, each sample's after the previous ones'
        flags = np.ones(n, np.bool_)
        counts = np.bincount(sample, weights=length, minlength=len(frames)).astype(np.int64)
    else:
        flags = np.ascontiguousarray(mask).reshape(mask.size)
        counts = np.full(len(mask), mask.size // max(len(mask), 1), np.int64)
    slots = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    if kind == COPY:
        placed = _copy_rows(table, start, length, sample, flags, slots, *out)
    else:
        placed = _move_polylines(table, start, length, sample, frames, flags, slots, *out)
    if not placed:
        raise ValueError("move_rows: a sample has more rows than its mask sets")
    return out


def _within(start: NDArray[np.int64], length: NDArray[np.int64], rows: int) -> bool:
    """Every run ``start[r] : start[r] + length[r]`` lies within ``rows`` rows."""
    return not len(start) or bool(
        start.min() >= 0 and length.min() >= 0 and (start + length).max() <= rows
    )


@numba.njit(cache=True)
def _scatter_masked(
    mask: Any, lo: Any, hi: Any, values: Any, out: Any
) -> bool:  # pragma: no cover - compiled
    entries = mask.shape[1]
    for k in range(mask.shape[0]):
        at = lo[k]
        for p in range(entries):
            if mask[k, p]:
                if at >= hi[k]:
                    return False
                for q in range(values.shape[1]):
                    out[k * entries + p, q] = values[at, q]
                at += 1
        if at != hi[k]:
            return False
    return True


def scatter_masked(
    mask: NDArray[np.bool_],
    lo: NDArray[np.int64],
    hi: NDArray[np.int64],
    values: NDArray[Any],
    out: NDArray[Any],
) -> None:
    """Write each sample's packed entries to the places its mask marks (the rest untouched).

    Args:
        mask: ``(b, P)`` bool.
        lo: ``(b,)`` int64: sample ``k``'s entries are ``values[lo[k]:hi[k]]``, in row-major
            order of ``mask[k]``.
        hi: ``(b,)`` int64.
        values: ``(M, c)`` (any strides).
        out: ``(b * P, c)``, same dtype.

    Raises:
        ValueError: when a sample's entry count differs from its mask's, or its entries lie
            outside ``values`` (a damaged shard).
    """
    lo, hi = np.ascontiguousarray(lo, dtype=np.int64), np.ascontiguousarray(hi, dtype=np.int64)
    if len(lo) != len(mask) or len(hi) != len(mask) or not _within(lo, hi - lo, len(values)):
        raise ValueError(f"scatter_masked: entries outside the {len(values)} values")
    if not _scatter_masked(np.ascontiguousarray(mask), lo, hi, values, out):
        raise ValueError("scatter_masked: a sample's entry count differs from its mask's")


@numba.njit(cache=True)
def _unpack_rows(bits: Any, rows: Any, out: Any) -> None:  # pragma: no cover - compiled
    for k in range(len(rows)):
        row = bits[rows[k]]
        for p in range(out.shape[1]):
            out[k, p] = (row[p >> 3] >> (7 - (p & 7))) & 1


def unpack_rows(bits: NDArray[np.uint8], rows: NDArray[np.int64], count: int) -> NDArray[np.bool_]:
    """``np.unpackbits(bits[rows], axis=1, count=count)`` as bool, in one pass."""
    out = np.empty((len(rows), count), dtype=np.bool_)
    if count > 8 * bits.shape[1]:
        raise ValueError(f"unpack_rows: {count} bits asked of rows of {bits.shape[1]} bytes")
    _unpack_rows(bits, rows, out)
    return out


@numba.njit(cache=True)
def _run_ids(bits: Any, first: Any, counts: Any, out: Any) -> None:  # pragma: no cover - compiled
    at = 0
    for k in range(len(first)):
        run = -1
        for i in range(first[k], first[k] + counts[k]):
            run += (bits[i >> 3] >> (7 - (i & 7))) & 1
            out[at] = run
            at += 1


def run_ids(
    bits: NDArray[np.uint8],
    first: NDArray[Any],
    counts: NDArray[Any],
    out: NDArray[np.int64] | None = None,
) -> NDArray[np.int64]:
    """Run numbers from packed run-start flags, restarting at 0 in each sample.

    Args:
        bits: ``np.packbits`` of the flags of every row of the shard.
        first: ``(b,)`` first row of each sample.
        counts: ``(b,)`` its rows.
        out: ``(sum(counts),)`` int64 to write into (new when None).

    Returns:
        ``out``: per row the number of run starts up to it in its sample, - 1.
    """
    first = np.ascontiguousarray(first, dtype=np.int64)
    counts = np.ascontiguousarray(counts, dtype=np.int64)
    n = int(counts.sum())
    if out is None:
        out = np.empty(n, np.int64)
    if len(out) != n or not _within(first, counts, 8 * len(bits)):
        raise ValueError(f"run_ids: rows outside the {8 * len(bits)} flags or the output")
    _run_ids(bits, first, counts, out)
    return out


@numba.njit(cache=True, inline="always")
def _same_row(a: Any, i: int, b: Any, j: int) -> bool:  # pragma: no cover - compiled
    for q in range(a.shape[1]):  # noqa: SIM110 - a plain loop compiles to a plain loop
        if a[i, q] != b[j, q]:
            return False
    return True


@numba.njit(cache=True, inline="always")
def _row_hash(a: Any, i: int) -> Any:  # pragma: no cover - compiled
    # FNV-1a over the row's words, then murmur3's finaliser: FNV's low bits depend only on
    # the words' low bits, which round map coordinates share (synthetic maps: all zero)
    h = np.uint64(0xCBF29CE484222325)
    for q in range(a.shape[1]):
        h = (h ^ np.uint64(a[i, q])) * np.uint64(0x100000001B3)
    h = (h ^ (h >> np.uint64(33))) * np.uint64(0xFF51AFD7ED558CCD)
    h = (h ^ (h >> np.uint64(33))) * np.uint64(0xC4CEB9FE1A85EC53)
    h ^= h >> np.uint64(33)
    return np.int64(h & np.uint64(0x7FFFFFFFFFFFFFFF))


@numba.njit(cache=True)
def _find_rows(candidates: Any, wanted: Any, out: Any) -> bool:  # pragma: no cover - compiled
    size = 2
    while size < 2 * len(candidates):
        size *= 2
    slots = np.full(size, -1, np.int64)
    for i in range(len(candidates)):  # open addressing; the first of equal rows stays
        h = _row_hash(candidates, i) & (size - 1)
        while slots[h] >= 0 and not _same_row(candidates, slots[h], candidates, i):
            h = (h + 1) & (size - 1)
        if slots[h] < 0:
            slots[h] = i
    for r in range(len(wanted)):
        h = _row_hash(wanted, r) & (size - 1)
        while slots[h] >= 0 and not _same_row(candidates, slots[h], wanted, r):
            h = (h + 1) & (size - 1)
        if slots[h] < 0:
            return False
        out[r] = slots[h]
    return True


def find_rows(
    candidates: NDArray[np.uint32], wanted: NDArray[np.uint32]
) -> NDArray[np.int64] | None:
    """For each wanted row, the first candidate row with the same bits; None when one has none.

    Args:
        candidates: ``(m, w)`` rows (the bits of float32 values).
        wanted: ``(n, w)``.

    Returns:
        ``(n,)`` int64 indices into ``candidates``, or None.
    """
    if candidates.shape[1:] != wanted.shape[1:]:
        raise ValueError(f"find_rows: rows {candidates.shape[1:]} and {wanted.shape[1:]}")
    out = np.empty(len(wanted), np.int64)
    if not _find_rows(np.ascontiguousarray(candidates), np.ascontiguousarray(wanted), out):
        return None
    return out
