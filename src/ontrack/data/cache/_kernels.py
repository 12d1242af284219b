"""Compiled loop that moves world-frame map rows into their samples' agent frames (numba).

One pass over the rows, no temporaries: loading a world-referenced shard costs less than
copying the agent-frame rows it replaces would. The arithmetic is extraction's, operation for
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
#: edges (start, end, start normal, end normal).
POLYLINE, CENTERLINE, AREA = range(3)


@numba.njit(cache=True, inline="always")
def _wrap_angle(a: float) -> float:  # pragma: no cover - compiled
    # geometry.frames.wrap_angle, pi - mod(pi - a, 2 pi), with numpy's float remainder
    # (fmod, then moved to the divisor's sign; a zero remainder takes the divisor's sign)
    two_pi = 2.0 * math.pi
    m = np.fmod(math.pi - a, two_pi)
    if m != 0.0:
        if m < 0.0:
            m += two_pi
    else:
        m = math.copysign(0.0, two_pi)
    out: float = math.pi - m
    return out


@numba.njit(cache=True)
def _move_rows(
    table: Any,
    run_start: Any,
    run_length: Any,
    run_sample: Any,
    frames: Any,
    kind: int,
    dest: Any,
    head: Any,
    tail: Any,
) -> None:  # pragma: no cover - compiled
    at = 0
    for r in range(len(run_length)):
        k = run_sample[r]
        c, s = frames[k, COS], frames[k, SIN]
        ox, oy = frames[k, OX], frames[k, OY]
        for i in range(run_start[r], run_start[r] + run_length[r]):
            j = dest[at] if len(dest) else at
            if kind == AREA:
                r00, r01, r10, r11 = frames[k, R00], frames[k, R01], frames[k, R10], frames[k, R11]
                x, y = table[i, 0], table[i, 1]
                head[j, 0] = (x * r00 + y * r01) + frames[k, TX]
                head[j, 1] = (x * r10 + y * r11) + frames[k, TY]
                for q in range(3):
                    x, y = table[i, 2 * q + 2], table[i, 2 * q + 3]
                    ax, ay = x * r00 + y * r01, x * r10 + y * r11
                    if q == 0:
                        ax, ay = ax + frames[k, TX], ay + frames[k, TY]
                    tail[j, 2 * q] = ax
                    tail[j, 2 * q + 1] = ay
            else:
                dx = table[i, 0] - ox
                dy = table[i, 1] - oy
                head[j, 0] = c * dx + s * dy
                head[j, 1] = -s * dx + c * dy
                if kind == POLYLINE:
                    u, v = table[i, 2], table[i, 3]
                    tail[j, 0] = c * u + s * v
                    tail[j, 1] = -s * u + c * v
                else:
                    tail[j, 0] = _wrap_angle(table[i, 2] - frames[k, YAW])
            at += 1


def move_rows(
    table: NDArray[np.float64],
    runs: tuple[NDArray[Any], NDArray[Any], NDArray[np.int64]],
    frames: NDArray[np.float64],
    kind: int,
    out: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None,
    dest: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Rows ``table[start : start + length]`` of each run, moved into its sample's frame.

    Args:
        table: ``(R, width)`` float64 world rows.
        runs: ``(start, length, sample)`` per run: its first row, row count and sample (row
            of ``frames``).
        frames: ``(b, 11)`` frame parameters (:data:`OX` ... :data:`YAW`).
        kind: :data:`POLYLINE`, :data:`CENTERLINE` or :data:`AREA`.
        out: float32 ``(M, 2)`` and ``(M, width - 2)`` to write the first two and the other
            columns into (new ``(n, ...)`` arrays when None).
        dest: row of ``out`` of each moved row (consecutive from 0 when None).

    Returns:
        ``out``: the ``n = sum(length)`` moved rows, runs in order, at rows ``dest``.
    """
    start, length, sample = (np.ascontiguousarray(a, dtype=np.int64) for a in runs)
    if out is None:
        n = int(length.sum())
        out = (np.zeros((n, 2), np.float32), np.zeros((n, table.shape[1] - 2), np.float32))
    _move_rows(
        np.ascontiguousarray(table, dtype=np.float64),
        start,
        length,
        sample,
        np.ascontiguousarray(frames, dtype=np.float64),
        kind,
        np.zeros(0, np.int64) if dest is None else np.ascontiguousarray(dest, dtype=np.int64),
        *out,
    )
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


@numba.njit(cache=True)
def _copy_rows(
    rows: Any, run_start: Any, run_length: Any, dest: Any, head: Any, tail: Any
) -> None:  # pragma: no cover - compiled
    at = 0
    width = rows.shape[1]
    for r in range(len(run_length)):
        for i in range(run_start[r], run_start[r] + run_length[r]):
            j = dest[at] if len(dest) else at
            head[j, 0] = rows[i, 0]
            head[j, 1] = rows[i, 1]
            for q in range(2, width):
                tail[j, q - 2] = rows[i, q]
            at += 1


def copy_rows(
    rows: NDArray[np.float32],
    runs: tuple[NDArray[Any], NDArray[Any]],
    out: tuple[NDArray[np.float32], NDArray[np.float32]] | None = None,
    dest: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Rows ``rows[start : start + length]`` of each run, as they are.

    :func:`move_rows`' counterpart for agent-frame rows stored inline (same ``out``, ``dest``).
    """
    start, length = (np.ascontiguousarray(a, dtype=np.int64) for a in runs)
    if out is None:
        n = int(length.sum())
        out = (np.zeros((n, 2), np.float32), np.zeros((n, rows.shape[1] - 2), np.float32))
    none = np.zeros(0, np.int64)
    target = none if dest is None else np.ascontiguousarray(dest, dtype=np.int64)
    _copy_rows(rows, start, length, target, *out)
    return out
