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

#: Columns of the per-sample frame parameters (see :func:`~ontrack.data.cache.compact.frame_parameters`).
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
    return math.pi - m


@numba.njit(cache=True)
def _move_rows(
    table: Any,
    run_start: Any,
    run_length: Any,
    run_sample: Any,
    frames: Any,
    kind: int,
    dest: Any,
    out: Any,
) -> None:  # pragma: no cover - compiled
    at = 0
    for r in range(len(run_length)):
        f = frames[run_sample[r]]
        c, s = f[COS], f[SIN]
        for i in range(run_start[r], run_start[r] + run_length[r]):
            w = table[i]
            o = out[dest[at]] if len(dest) else out[at]
            if kind == AREA:
                for k in range(4):
                    x, y = w[2 * k], w[2 * k + 1]
                    ax = x * f[R00] + y * f[R01]
                    ay = x * f[R10] + y * f[R11]
                    if k < 2:
                        ax = ax + f[TX]
                        ay = ay + f[TY]
                    o[2 * k] = ax
                    o[2 * k + 1] = ay
            else:
                dx = w[0] - f[OX]
                dy = w[1] - f[OY]
                o[0] = c * dx + s * dy
                o[1] = -s * dx + c * dy
                if kind == POLYLINE:
                    o[2] = c * w[2] + s * w[3]
                    o[3] = -s * w[2] + c * w[3]
                else:
                    o[2] = _wrap_angle(w[2] - f[YAW])
            at += 1


def move_rows(
    table: NDArray[np.float64],
    runs: tuple[NDArray[Any], NDArray[Any], NDArray[np.int64]],
    frames: NDArray[np.float64],
    kind: int,
    out: NDArray[np.float32] | None = None,
    dest: NDArray[np.int64] | None = None,
) -> NDArray[np.float32]:
    """Rows ``table[start : start + length]`` of each run, moved into its sample's frame.

    Args:
        table: ``(R, width)`` float64 world rows.
        runs: ``(start, length, sample)`` per run: its first row, row count and sample (row
            of ``frames``).
        frames: ``(b, 11)`` frame parameters (:data:`OX` ... :data:`YAW`).
        kind: :data:`POLYLINE`, :data:`CENTERLINE` or :data:`AREA`.
        out: ``(M, width)`` float32 to write into (a new ``(n, width)`` when None).
        dest: row of ``out`` of each moved row (consecutive from 0 when None).

    Returns:
        ``out``: the ``n = sum(length)`` moved rows, runs in order, at rows ``dest``.
    """
    start, length, sample = (np.ascontiguousarray(a, dtype=np.int64) for a in runs)
    if out is None:
        out = np.zeros((int(length.sum()), table.shape[1]), dtype=np.float32)
    _move_rows(
        np.ascontiguousarray(table, dtype=np.float64),
        start,
        length,
        sample,
        np.ascontiguousarray(frames, dtype=np.float64),
        kind,
        np.zeros(0, np.int64) if dest is None else np.ascontiguousarray(dest, dtype=np.int64),
        out,
    )
    return out
