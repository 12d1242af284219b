"""Compiled CPU kernels of the scene attack (numba): one pass per field and variant.

Same arithmetic as the torch path of :mod:`ontrack.attack.scene` (float64 inside, results
stored in the output's dtype), fused so that a variant costs one read and one write of every
piece instead of a dozen temporaries. Points with ``x < border`` are copied, never recomputed.
Serial, GIL-free, cached on disk after the first compilation (a few seconds per dtype).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_KIND_IDS = {"smooth_turn": 0, "double_turn": 1, "ripple_road": 2}
_TURN = 10.0
_RIPPLE_K = 2.0 * math.pi / 60.0


@numba.njit(cache=True, inline="always")
def _turn(u: float, power: float, derivative: int) -> float:  # pragma: no cover - numba
    if u < 0.0:
        return 0.0
    if u < _TURN:
        if derivative == 0:
            return power * u**3 / 3000.0
        if derivative == 1:
            return power * u**2 / 1000.0
        return power * u / 500.0
    if derivative == 0:
        return power * u / _TURN - 2.0 * power / 3.0
    if derivative == 1:
        return power / _TURN
    return 0.0


@numba.njit(cache=True, inline="always")
def _offset(u: float, kind: int, power: float, derivative: int) -> float:  # pragma: no cover
    if kind == 0:
        return _turn(u, power, derivative)
    if kind == 1:
        return _turn(u, power, derivative) - _turn(u - _TURN, power, derivative)
    if u < 0.0:
        return 0.0
    if derivative == 0:
        return power * (1.0 - math.cos(_RIPPLE_K * u))
    if derivative == 1:
        return power * _RIPPLE_K * math.sin(_RIPPLE_K * u)
    return power * _RIPPLE_K * _RIPPLE_K * math.cos(_RIPPLE_K * u)


@numba.njit(cache=True, nogil=True)
def _profile_kernel(x, kind, border, derivative, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    for i in range(x.shape[0]):
        out[i] = _offset(x[i] - border, kind, 1.0, derivative) if x[i] >= border else 0.0


@numba.njit(cache=True, nogil=True)
def _shift_kernel(points, valid, unit, index, power, border, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    scatter = index.shape[0] > 0
    for i in range(points.shape[0]):
        j = index[i] if scatter else i
        x = points[i, 0]
        out[j, 0] = x
        if valid[i] and x >= border:
            out[j, 1] = points[i, 1] + power * unit[i]
        else:
            out[j, 1] = points[i, 1]


@numba.njit(cache=True, nogil=True)
def _tangent_kernel(points, vectors, valid, slope, power, border, normalise, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    for i in range(points.shape[0]):
        dx, dy = vectors[i, 0], vectors[i, 1]
        if valid[i] and points[i, 0] >= border:
            ty = dy + power * slope[i] * dx
            n = math.sqrt(dx * dx + ty * ty) if normalise else 1.0
            if n > 0.0:
                out[i, 0] = dx / n
                out[i, 1] = ty / n
            else:
                out[i, 0] = dx
                out[i, 1] = ty
        else:
            out[i, 0] = dx
            out[i, 1] = dy


@numba.njit(cache=True, nogil=True)
def _turn_kernel(points, angles, cos, sin, valid, slope, index, power, border, out):  # type: ignore[no-untyped-def]  # pragma: no cover
    scatter = index.shape[0] > 0
    for i in range(points.shape[0]):
        j = index[i] if scatter else i
        if valid[i] and points[i, 0] >= border:
            c = cos[i]
            t = math.atan2(sin[i] + power * slope[i] * c, c)
            out[j] = t if t > -math.pi else t + 2.0 * math.pi
        else:
            out[j] = angles[i]


@numba.njit(cache=True, inline="always")
def _residual(rx, ry, x, kind, power, border):  # type: ignore[no-untyped-def]  # pragma: no cover
    if math.sqrt(rx * rx + ry * ry) <= 0.5:
        return 0.0, 0.0
    if x >= border:
        rx = rx - _offset(x - border, kind, power, 1) * ry
    n = math.sqrt(rx * rx + ry * ry)
    return rx / n, ry / n


@numba.njit(cache=True, nogil=True)
def _area_kernel(  # type: ignore[no-untyped-def]  # pragma: no cover
    p0,
    p1,
    unit0,
    unit1,
    prev,
    nxt,
    source,
    whole,
    start_res,
    end_res,
    stored_sn,
    stored_en,
    index,
    kind,
    power,
    border,
    out_start,
    out_end,
    out_sn,
    out_en,
):
    s = p0.shape[0]
    normal = np.empty((s, 2))
    fixed = np.empty(s, dtype=np.bool_)
    # Backwards, so that a piece's end can reuse the warped start of the piece that follows it
    # in the array (the same point bit for bit whenever next == i + 1): one offset per vertex.
    for i in range(s - 1, -1, -1):
        x0, x1 = p0[i, 0], p1[i, 0]
        j = index[i]
        out_start[j, 0] = x0
        out_start[j, 1] = (
            p0[i, 1] + _offset(x0 - border, kind, power, 0) if x0 >= border else p0[i, 1]
        )
        out_end[j, 0] = x1
        if nxt[i] == i + 1:
            out_end[j, 1] = out_start[index[i + 1], 1]
        elif x1 >= border:
            out_end[j, 1] = p1[i, 1] + power * unit1[i]
        else:
            out_end[j, 1] = p1[i, 1]
        # normals from the warped points in the output dtype, as the torch path does
        dx = out_end[j, 0] - out_start[j, 0]
        dy = out_end[j, 1] - out_start[j, 1]
        n = math.sqrt(dx * dx + dy * dy)
        if n > 0.0:
            normal[i, 0] = dy / n
            normal[i, 1] = -dx / n
        else:
            normal[i, 0] = 0.0
            normal[i, 1] = 0.0
        fixed[i] = x0 < border and x1 < border
    for i in range(s):
        j = index[i]
        k = source[i]
        if whole[i] and fixed[i] and (prev[i] < 0 or fixed[prev[i]]):
            out_sn[j, 0] = stored_sn[k, 0]
            out_sn[j, 1] = stored_sn[k, 1]
        else:
            if prev[i] >= 0:
                qx, qy = normal[prev[i], 0], normal[prev[i], 1]
            else:
                qx, qy = _residual(start_res[k, 0], start_res[k, 1], p0[i, 0], kind, power, border)
            out_sn[j, 0] = normal[i, 0] + qx
            out_sn[j, 1] = normal[i, 1] + qy
        if whole[i] and fixed[i] and (nxt[i] < 0 or fixed[nxt[i]]):
            out_en[j, 0] = stored_en[k, 0]
            out_en[j, 1] = stored_en[k, 1]
        else:
            if nxt[i] >= 0:
                qx, qy = normal[nxt[i], 0], normal[nxt[i], 1]
            else:
                qx, qy = _residual(end_res[k, 0], end_res[k, 1], p1[i, 0], kind, power, border)
            out_en[j, 0] = normal[i, 0] + qx
            out_en[j, 1] = normal[i, 1] + qy


_NO_INDEX = np.zeros(0, dtype=np.int64)


def profile(x: np.ndarray, kind: str, border: float, derivative: int) -> np.ndarray:
    """``f`` (or a derivative) of the warp of power 1 at ``x`` (any shape), 0 below the border.

    Every warp is linear in its power, so one profile per kind serves all its powers.
    """
    flat = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    out = np.empty_like(flat)
    _profile_kernel(flat, _KIND_IDS[kind], float(border), int(derivative), out)
    return out.reshape(np.shape(x))


def shift(
    points: np.ndarray, valid: np.ndarray, unit: np.ndarray, power: float, border: float
) -> np.ndarray:
    """``(..., 2)`` points moved by ``power * unit`` where valid and past the border."""
    flat = points.reshape(-1, 2)
    out = np.empty_like(flat)
    _shift_kernel(
        flat, valid.reshape(-1), unit.reshape(-1), _NO_INDEX, float(power), float(border), out
    )
    return out.reshape(points.shape)


def tangents(
    points: np.ndarray,
    vectors: np.ndarray,
    valid: np.ndarray,
    slope: np.ndarray,
    power: float,
    border: float,
    *,
    normalise: bool,
) -> np.ndarray:
    """Vectors ``(..., 2)`` at ``points`` through the Jacobian (``slope`` of power 1)."""
    out = np.empty_like(vectors.reshape(-1, 2))
    _tangent_kernel(
        points.reshape(-1, 2), vectors.reshape(-1, 2), valid.reshape(-1), slope.reshape(-1),
        float(power), float(border), normalise, out,
    )  # fmt: skip
    return out.reshape(vectors.shape)


def turn(
    points: np.ndarray,
    angles: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    valid: np.ndarray,
    slope: np.ndarray,
    power: float,
    border: float,
    index: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Headings at ``points`` through the Jacobian, wrapped to (-pi, pi] (``cos``/``sin`` given).

    With ``index`` the results go to ``out[index]``; else a new array shaped like ``angles``.
    """
    target = np.empty_like(angles.reshape(-1)) if out is None else out
    _turn_kernel(
        points.reshape(-1, 2), angles.reshape(-1), cos.reshape(-1), sin.reshape(-1),
        valid.reshape(-1), slope.reshape(-1), _NO_INDEX if index is None else index,
        float(power), float(border), target,
    )  # fmt: skip
    return target if out is not None else target.reshape(angles.shape)


def scatter_shift(
    points: np.ndarray,
    unit: np.ndarray,
    index: np.ndarray,
    power: float,
    border: float,
    out: np.ndarray,
) -> None:
    """Points ``(S, 2)`` moved by ``power * unit`` into rows ``index`` of ``out``."""
    every = np.ones(len(points), dtype=np.bool_)
    _shift_kernel(points, every, unit, index, float(power), float(border), out)


def warp_area(
    p0: np.ndarray,
    p1: np.ndarray,
    unit0: np.ndarray,
    unit1: np.ndarray,
    prev: np.ndarray,
    nxt: np.ndarray,
    source: np.ndarray,
    whole: np.ndarray,
    start_res: np.ndarray,
    end_res: np.ndarray,
    stored_sn: np.ndarray,
    stored_en: np.ndarray,
    index: np.ndarray,
    kind: str,
    power: float,
    border: float,
    rows: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Warped pieces and pseudo-normals scattered into ``rows`` zero-padded rows."""
    out = [np.zeros((rows, 2), dtype=p0.dtype) for _ in range(4)]
    _area_kernel(
        p0, p1, unit0, unit1, prev, nxt, source, whole, start_res, end_res, stored_sn, stored_en,
        index, _KIND_IDS[kind], float(power), float(border), *out,
    )  # fmt: skip
    return out[0], out[1], out[2], out[3]


@numba.njit(cache=True, nogil=True)
def _pieces_kernel(  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    start, end, n, scene, prev_edge, next_edge, batch, p0, p1, source, prev, nxt, index
):
    k = start.shape[0]
    first = np.empty(k, dtype=np.int64)
    per_scene = np.zeros(batch, dtype=np.int64)
    total = 0
    for e in range(k):
        first[e] = total
        total += n[e]
        per_scene[scene[e]] += n[e]
    width = 0
    for b in range(batch):
        width = max(width, per_scene[b])
    slot = np.zeros(batch, dtype=np.int64)
    for e in range(k):
        m = n[e]
        sx, sy = start[e, 0], start[e, 1]
        dx, dy = end[e, 0] - sx, end[e, 1] - sy
        for j in range(m):
            i = first[e] + j
            if j == 0:
                p0[i, 0] = sx
                p0[i, 1] = sy
            else:
                t = j / m
                p0[i, 0] = sx + t * dx
                p0[i, 1] = sy + t * dy
            if j == m - 1:
                p1[i, 0] = end[e, 0]
                p1[i, 1] = end[e, 1]
            else:
                t = (j + 1) / m
                p1[i, 0] = sx + t * dx
                p1[i, 1] = sy + t * dy
            source[i] = e
            if j > 0:
                prev[i] = i - 1
            elif prev_edge[e] >= 0:
                prev[i] = first[prev_edge[e]] + n[prev_edge[e]] - 1
            else:
                prev[i] = -1
            if j < m - 1:
                nxt[i] = i + 1
            elif next_edge[e] >= 0:
                nxt[i] = first[next_edge[e]]
            else:
                nxt[i] = -1
            b = scene[e]
            index[i] = b * width + slot[b]
            slot[b] += 1
    return width


def pieces(
    start: np.ndarray,
    end: np.ndarray,
    n: np.ndarray,
    scene: np.ndarray,
    prev_edge: np.ndarray,
    next_edge: np.ndarray,
    batch: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Cut segments into ``n`` equal pieces: ``p0, p1, source, prev, next, index, width``.

    ``prev``/``next`` link consecutive pieces (through ``prev_edge``/``next_edge`` between
    segments, -1 where none); ``index`` is the flat row ``scene * width + slot`` of each piece in
    a padded ``(batch, width)`` layout, pieces of a scene in segment order.
    """
    total = int(n.sum())
    p0 = np.empty((total, 2), dtype=start.dtype)
    p1 = np.empty((total, 2), dtype=start.dtype)
    source, prev, nxt, index = (np.empty(total, dtype=np.int64) for _ in range(4))
    width = _pieces_kernel(
        np.ascontiguousarray(start), np.ascontiguousarray(end), n.astype(np.int64),
        scene.astype(np.int64), prev_edge.astype(np.int64), next_edge.astype(np.int64),
        int(batch), p0, p1, source, prev, nxt, index,
    )  # fmt: skip
    return p0, p1, source, prev, nxt, index, int(width)
