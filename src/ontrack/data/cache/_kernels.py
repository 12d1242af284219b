"""Compiled loops of the cache loader (numba): map rows, masked fields, packed masks.

Each writes a batch's values straight to their final arrays, one pass, no temporaries:
:func:`move_rows` moves world-frame map rows into their samples' agent frames (for polylines,
to the places their validity mask marks), :func:`scatter_masked` puts the packed entries of a
masked field in place, :func:`unpack_rows` unpacks mask bits. The arithmetic is extraction's, operation for
operation in float64 (numba contracts no multiply-add unless asked to), then rounded to
float32; the cache writer decodes every sample through this loop and compares it with the
extracted one bit for bit, so a difference could only cost size, never correctness.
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


@numba.njit(cache=True, inline="always")
def _move_point(
    table: Any, i: int, frame: Any, kind: int, head: Any, tail: Any, j: int
) -> None:  # pragma: no cover - compiled
    # crop_polylines / crop_centerlines: rotate(xy - origin, yaw) with math's cos and sin;
    # directions by rotate, headings by wrap_angle(heading - yaw)
    c, s = frame[COS], frame[SIN]
    dx = table[i, 0] - frame[OX]
    dy = table[i, 1] - frame[OY]
    head[j, 0] = c * dx + s * dy
    head[j, 1] = -s * dx + c * dy
    if kind == POLYLINE:
        u, v = table[i, 2], table[i, 3]
        tail[j, 0] = c * u + s * v
        tail[j, 1] = -s * u + c * v
    else:
        tail[j, 0] = _wrap_angle(table[i, 2] - frame[YAW])


@numba.njit(cache=True, inline="always")
def _move_edge(
    table: Any, i: int, frame: Any, head: Any, tail: Any, j: int
) -> None:  # pragma: no cover - compiled
    # the boundary's own transform: points by x R^T + t, normals by x R^T
    r00, r01, r10, r11 = frame[R00], frame[R01], frame[R10], frame[R11]
    x, y = table[i, 0], table[i, 1]
    head[j, 0] = (x * r00 + y * r01) + frame[TX]
    head[j, 1] = (x * r10 + y * r11) + frame[TY]
    x, y = table[i, 2], table[i, 3]
    tail[j, 0] = (x * r00 + y * r01) + frame[TX]
    tail[j, 1] = (x * r10 + y * r11) + frame[TY]
    for q in (4, 6):
        x, y = table[i, q], table[i, q + 1]
        tail[j, q - 2] = x * r00 + y * r01
        tail[j, q - 1] = x * r10 + y * r11


@numba.njit(cache=True)
def _move_rows(
    table: Any,
    run_start: Any,
    run_length: Any,
    run_sample: Any,
    frames: Any,
    kind: int,
    mask: Any,
    head: Any,
    tail: Any,
) -> bool:  # pragma: no cover - compiled
    masked = mask.shape[0] > 0
    entries = mask.shape[1]
    at, k, p = 0, -1, -1
    for r in range(len(run_length)):
        if run_sample[r] != k:
            k, p = run_sample[r], -1
        frame = frames[k]
        for i in range(run_start[r], run_start[r] + run_length[r]):
            if masked:  # the next entry of the sample's mask
                p += 1
                while p < entries and not mask[k, p]:
                    p += 1
                if p == entries:
                    return False
                j = k * entries + p
            else:
                j = at
                at += 1
            if kind == AREA:
                _move_edge(table, i, frame, head, tail, j)
            elif kind == COPY:
                head[j, 0] = table[i, 0]
                head[j, 1] = table[i, 1]
                for q in range(2, table.shape[1]):
                    tail[j, q - 2] = table[i, q]
            else:
                _move_point(table, i, frame, kind, head, tail, j)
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
            of ``frames``; a sample's runs are consecutive).
        frames: ``(b, 11)`` frame parameters (:data:`OX` ... :data:`YAW`).
        kind: :data:`POLYLINE`, :data:`CENTERLINE`, :data:`AREA` or :data:`COPY`.
        out: float32 ``(M, 2)`` and ``(M, width - 2)`` (any strides: views of one
            ``(M, width)`` array give whole rows) to write the first two and the other
            columns into; new ``(n, ...)`` arrays when None.
        mask: ``(b, P)`` bool: sample ``k``'s rows go, in order, to rows ``k * P + p`` of
            ``out`` for the entries ``p`` its mask sets (``M = b * P``; the others are left as
            they are); None: the ``n = sum(length)`` rows go to rows ``0 .. n - 1``.

    Returns:
        ``out``.

    Raises:
        ValueError: when a run lies outside ``table``, or the rows do not fit ``out`` (or
            their count per sample differs from the mask's).
    """
    start, length, sample = (np.ascontiguousarray(a, dtype=np.int64) for a in runs)
    n = int(length.sum())
    if out is None:
        out = (np.empty((n, 2), np.float32), np.empty((n, table.shape[1] - 2), np.float32))
    room = n if mask is None else mask.size
    if len(out[0]) != room or len(out[1]) != room or not _within(start, length, len(table)):
        raise ValueError(f"move_rows: runs outside the {len(table)} rows or the output")
    flags = np.zeros((0, 0), np.bool_) if mask is None else np.ascontiguousarray(mask)
    if not _move_rows(table, start, length, sample, frames, kind, flags, *out):
        raise ValueError("move_rows: a sample has more rows than its mask has entries")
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
def _run_ids(bits: Any, first: Any, counts: Any) -> Any:  # pragma: no cover - compiled
    out = np.empty(counts.sum(), dtype=np.int64)
    at = 0
    for k in range(len(first)):
        run = -1
        for i in range(first[k], first[k] + counts[k]):
            run += (bits[i >> 3] >> (7 - (i & 7))) & 1
            out[at] = run
            at += 1
    return out


def run_ids(bits: NDArray[np.uint8], first: NDArray[Any], counts: NDArray[Any]) -> NDArray[Any]:
    """Run numbers from packed run-start flags, restarting at 0 in each sample.

    Args:
        bits: ``np.packbits`` of the flags of every row of the shard.
        first: ``(b,)`` first row of each sample.
        counts: ``(b,)`` its rows.

    Returns:
        ``(sum(counts),)`` int64: per row the number of run starts up to it in its sample, - 1.
    """
    out: NDArray[Any] = _run_ids(
        np.ascontiguousarray(bits),
        np.ascontiguousarray(first, dtype=np.int64),
        np.ascontiguousarray(counts, dtype=np.int64),
    )
    return out
