"""Differentiable point-to-segment primitives.

All functions broadcast over leading dimensions. Segments are given by their start ``a`` and end
``b`` (``(..., 2)``, metres). A zero-length segment (``a == b``) is a point: its projection
parameter is 0.
"""

from __future__ import annotations

import torch
from torch import Tensor


def cross2(u: Tensor, v: Tensor) -> Tensor:
    """z-component of the 3-D cross product of two 2-D vectors, ``u_x v_y - u_y v_x``.

    Positive when ``v`` points to the left of ``u`` (counter-clockwise).
    """
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def safe_norm(v: Tensor, dim: int = -1) -> Tensor:
    """Euclidean norm whose gradient is 0 (not NaN) at the zero vector.

    Args:
        v: vectors ``(..., D)``.
        dim: the dimension to reduce.

    Returns:
        ``(...)`` norms. Away from 0 the gradient is ``v / |v|``; at exactly 0 it is 0.
    """
    squared = (v * v).sum(dim)
    positive = squared > 0
    return torch.where(positive, torch.sqrt(torch.where(positive, squared, 1.0)), 0.0)


def projection_parameter(points: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Clamped parameter ``t`` in [0, 1] of the point of segment ``[a, b]`` nearest to ``points``.

    Args:
        points: ``(..., 2)``.
        a: segment starts, broadcastable with ``points``.
        b: segment ends, broadcastable with ``points``.

    Returns:
        ``(...)`` parameters; 0 for zero-length segments. Not differentiated (use it only to
        select the nearest feature; distances are recomputed differentiably).
    """
    edge = b - a
    length_sq = (edge * edge).sum(-1)
    dot = ((points - a) * edge).sum(-1)
    t = torch.where(length_sq > 0, dot / torch.where(length_sq > 0, length_sq, 1.0), 0.0)
    return t.clamp(0.0, 1.0)


def squared_distance_to_segments(points: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Squared Euclidean distance from points to segments (broadcasting).

    Args:
        points: ``(..., 2)``.
        a: segment starts, broadcastable with ``points``.
        b: segment ends, broadcastable with ``points``.

    Returns:
        ``(...)`` squared distances in m^2. A zero-length segment gives the squared distance to
        its point. Exact up to floating-point rounding; differentiable almost everywhere.
    """
    ax, ay, dx, dy, inverse = segment_terms(a, b)
    return squared_distance_xy(points[..., 0], points[..., 1], ax, ay, dx, dy, inverse)


def segment_terms(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Per-segment quantities for :func:`squared_distance_xy`: ``ax, ay, dx, dy, 1/|b-a|^2``.

    The inverse squared length is 0 for zero-length segments, which makes them points.
    """
    ax, ay = a[..., 0], a[..., 1]
    dx, dy = b[..., 0] - ax, b[..., 1] - ay
    length_sq = dx * dx + dy * dy
    inverse = torch.where(length_sq > 0, 1.0 / torch.where(length_sq > 0, length_sq, 1.0), 0.0)
    return ax, ay, dx, dy, inverse


def squared_distance_xy(
    px: Tensor, py: Tensor, ax: Tensor, ay: Tensor, dx: Tensor, dy: Tensor, inverse: Tensor
) -> Tensor:
    """Squared point-segment distance from separate coordinates (broadcasting, no grad needed).

    Same value as :func:`squared_distance_to_segments`, written component-wise because
    reductions over a trailing dimension of size 2 are slow on CPU.
    """
    wx = px - ax
    wy = py - ay
    t = ((wx * dx + wy * dy) * inverse).clamp(0.0, 1.0)
    cx = wx - t * dx
    cy = wy - t * dy
    return cx * cx + cy * cy
