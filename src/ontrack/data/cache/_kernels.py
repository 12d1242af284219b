"""Compiled loops of the cache loader (numba): map rows, masked fields, packed masks.

Each writes a batch's values straight to their final arrays, one pass, no temporaries, reading
a shard's columns where they lie (the samples ``rows`` of the shard, their runs or entries
found through the shard's own offsets, no index arrays built per batch). The map-row loops
move world-frame rows into their samples' agent frames (:func:`move_centerlines`,
:func:`move_edges`, :func:`move_polylines`, which puts each polyline row at the place its
validity mask marks) or copy agent-frame rows (:func:`copy_rows`, :func:`copy_polylines`);
:func:`scatter_masked` puts the packed entries of a masked field in place, :func:`unpack_rows`
unpacks mask bits, :func:`run_ids` numbers centreline runs. The arithmetic is extraction's,
operation for operation in float64 (numba contracts no multiply-add unless asked to), then
rounded to float32; the cache writer decodes every sample through these loops and compares it
with the extracted one bit for bit, so a difference could only cost size, never correctness.

The loops trust their indices (numba checks no bounds): the loader checks every offset and run
of a shard against the arrays it indexes once, when it opens the shard
(:class:`~ontrack.data.cache.compact_decode.ShardColumns`); what depends on the batch (a
polyline sample with more rows than its mask sets) the loops check themselves.

Map-row loops take ``(table, rows, run_offsets, run_start, run_length, frames, ...)``: sample
``rows[k]``'s rows are ``table[run_start[r] : run_start[r] + run_length[r]]`` for its runs
``r`` in ``run_offsets[rows[k]] : run_offsets[rows[k] + 1]`` (inline rows: one run per
sample), moved by ``frames[rows[k]]`` (``(B, 11)``, :data:`OX` ... :data:`YAW`); the first two
columns go to ``head``, the others to ``tail`` (float32, any strides).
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
#: edges (start, end, start normal, end normal).
POLYLINE, CENTERLINE, AREA = range(3)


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
def move_centerlines(
    table: Any,
    rows: Any,
    run_offsets: Any,
    run_start: Any,
    run_length: Any,
    frames: Any,
    head: Any,
    tail: Any,
) -> None:  # pragma: no cover - compiled
    # crop_centerlines: rotate(xy - origin, yaw) with math's cos and sin, then
    # wrap_angle(heading - yaw); rows consecutive. One loop per kind, without branches on
    # the kind or the destination: three times faster than a shared one
    at = 0
    for k in range(len(rows)):
        frame = frames[rows[k]]
        c, s, ox, oy, yaw = frame[COS], frame[SIN], frame[OX], frame[OY], frame[YAW]
        for r in range(run_offsets[rows[k]], run_offsets[rows[k] + 1]):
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
def move_edges(
    table: Any,
    rows: Any,
    run_offsets: Any,
    run_start: Any,
    run_length: Any,
    frames: Any,
    head: Any,
    tail: Any,
) -> None:  # pragma: no cover - compiled
    # the boundary's own transform: points by x R^T + t, normals by x R^T; rows consecutive
    at = 0
    for k in range(len(rows)):
        frame = frames[rows[k]]
        r00, r01, r10, r11 = frame[R00], frame[R01], frame[R10], frame[R11]
        tx, ty = frame[TX], frame[TY]
        for r in range(run_offsets[rows[k]], run_offsets[rows[k] + 1]):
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


@numba.njit(cache=True)
def copy_rows(
    table: Any,
    rows: Any,
    run_offsets: Any,
    run_start: Any,
    run_length: Any,
    frames: Any,
    head: Any,
    tail: Any,
) -> None:  # pragma: no cover - compiled
    # agent-frame rows as they are (frames unused: the signature of the moving loops)
    at = 0
    for k in range(len(rows)):
        for r in range(run_offsets[rows[k]], run_offsets[rows[k] + 1]):
            lo = run_start[r]
            for i in range(run_length[r]):
                head[at + i, 0] = table[lo + i, 0]
                head[at + i, 1] = table[lo + i, 1]
                for q in range(2, table.shape[1]):
                    tail[at + i, q - 2] = table[lo + i, q]
            at += run_length[r]


@numba.njit(cache=True, inline="always")
def _next_slot(mask: Any, slot: int, end: int) -> int:  # pragma: no cover - compiled
    # the first set entry of mask[slot:end], or end
    while slot < end and not mask[slot]:
        slot += 1
    return slot


@numba.njit(cache=True)
def move_polylines(
    table: Any,
    rows: Any,
    run_offsets: Any,
    run_start: Any,
    run_length: Any,
    frames: Any,
    mask: Any,
    head: Any,
    tail: Any,
) -> bool:  # pragma: no cover - compiled
    # crop_polylines: points by rotate(xy - origin, yaw), directions by rotate (math's cos
    # and sin); sample k's rows to the set entries of mask[k], in order (rows k * P + p)
    per = mask.shape[1]
    for k in range(len(rows)):
        frame = frames[rows[k]]
        c, s, ox, oy = frame[COS], frame[SIN], frame[OX], frame[OY]
        flags = mask[k]
        slot = 0
        for r in range(run_offsets[rows[k]], run_offsets[rows[k] + 1]):
            for i in range(run_start[r], run_start[r] + run_length[r]):
                slot = _next_slot(flags, slot, per)
                if slot == per:
                    return False
                dx = table[i, 0] - ox
                dy = table[i, 1] - oy
                head[k * per + slot, 0] = c * dx + s * dy
                head[k * per + slot, 1] = -s * dx + c * dy
                u, v = table[i, 2], table[i, 3]
                tail[k * per + slot, 0] = c * u + s * v
                tail[k * per + slot, 1] = -s * u + c * v
                slot += 1
    return True


@numba.njit(cache=True)
def copy_polylines(
    table: Any,
    rows: Any,
    run_offsets: Any,
    run_start: Any,
    run_length: Any,
    frames: Any,
    mask: Any,
    head: Any,
    tail: Any,
) -> bool:  # pragma: no cover - compiled
    # agent-frame rows as they are, placed as by move_polylines (frames unused)
    per = mask.shape[1]
    for k in range(len(rows)):
        flags = mask[k]
        slot = 0
        for r in range(run_offsets[rows[k]], run_offsets[rows[k] + 1]):
            for i in range(run_start[r], run_start[r] + run_length[r]):
                slot = _next_slot(flags, slot, per)
                if slot == per:
                    return False
                head[k * per + slot, 0] = table[i, 0]
                head[k * per + slot, 1] = table[i, 1]
                tail[k * per + slot, 0] = table[i, 2]
                tail[k * per + slot, 1] = table[i, 3]
                slot += 1
    return True


#: kind -> the loop that moves its world rows.
MOVERS: dict[int, Any] = {POLYLINE: move_polylines, CENTERLINE: move_centerlines, AREA: move_edges}


def move_rows(table: NDArray[np.float64], frame: NDArray[np.float64], kind: int) -> NDArray[Any]:
    """Every row of ``table`` moved into one sample's frame, as loading moves it.

    Args:
        table: ``(n, width)`` world rows, float64.
        frame: ``(1, 11)`` the sample's frame parameters.
        kind: :data:`POLYLINE`, :data:`CENTERLINE` or :data:`AREA`.

    Returns:
        ``(n, width)`` float32 agent-frame rows, in the order of ``table``.
    """
    n = len(table)
    moved = np.empty((n, table.shape[1]), np.float32)
    one_run = (np.zeros(1, np.int64), np.array([0, 1]), np.zeros(1, np.int64), np.array([n]))
    if kind == POLYLINE:  # every slot set: rows in order
        move_polylines(table, *one_run, frame, np.ones((1, n), np.bool_), moved, moved[:, 2:])
    else:
        MOVERS[kind](table, *one_run, frame, moved, moved[:, 2:])
    return moved


@numba.njit(cache=True)
def scatter_masked(
    mask: Any, rows: Any, offsets: Any, values: Any, out: Any
) -> bool:  # pragma: no cover - compiled
    # sample rows[k]'s entries values[offsets[rows[k]] : offsets[rows[k] + 1]] to the set
    # entries of mask[k] (rows k * P + p of out), in row-major order; the rest untouched.
    # False when the entry count differs from the mask's
    entries = mask.shape[1]
    for k in range(mask.shape[0]):
        at, hi = offsets[rows[k]], offsets[rows[k] + 1]
        for p in range(entries):
            if mask[k, p]:
                if at >= hi:
                    return False
                for q in range(values.shape[1]):
                    out[k * entries + p, q] = values[at, q]
                at += 1
        if at != hi:
            return False
    return True


@numba.njit(cache=True)
def unpack_rows(bits: Any, rows: Any, out: Any) -> None:  # pragma: no cover - compiled
    # np.unpackbits(bits[rows], axis=1, count=out.shape[1]) as bool, in one pass
    for k in range(len(rows)):
        row = bits[rows[k]]
        for p in range(out.shape[1]):
            out[k, p] = (row[p >> 3] >> (7 - (p & 7))) & 1


@numba.njit(cache=True)
def run_ids(bits: Any, rows: Any, offsets: Any, out: Any) -> None:  # pragma: no cover - compiled
    # per flag i of sample rows[k] (offsets[rows[k]] <= i < offsets[rows[k] + 1] of the
    # np.packbits run-start flags), the run starts up to it in its sample - 1; samples in order
    at = 0
    for k in range(len(rows)):
        run = -1
        for i in range(offsets[rows[k]], offsets[rows[k] + 1]):
            run += (bits[i >> 3] >> (7 - (i & 7))) & 1
            out[at] = run
            at += 1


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
