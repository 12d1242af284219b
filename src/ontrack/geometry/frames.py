"""Frames and angles: the one place for agent <-> world transforms and angle wrapping.

Conventions of the whole library: yaw = ``atan2(dy, dx)`` in radians, wrapped to ``(-pi, pi]``
(``-pi`` maps to ``pi``); the agent frame has its origin at the target's current position and
+x along its heading, so ``x_agent = R(-yaw) (x_world - origin)``. Every function takes numpy
arrays or torch tensors (and returns the same kind); torch versions are differentiable.

(The compiled search kernels in :mod:`ontrack.geometry._numba_kernels` keep their own scalar
copy of :func:`wrap_angle`, with the same convention, because numba cannot call these.)
"""

from __future__ import annotations

import math
from typing import TypeVar, overload

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

__all__ = ["agent_frame_transform", "rotate", "to_agent", "to_world", "wrap_angle"]

_A = TypeVar("_A", np.ndarray, Tensor)


@overload
def wrap_angle(angle: Tensor) -> Tensor: ...
@overload
def wrap_angle(angle: NDArray[np.floating] | float) -> NDArray[np.float64]: ...
def wrap_angle(angle: Tensor | NDArray[np.floating] | float) -> Tensor | NDArray[np.float64]:
    """Wrap radians to ``(-pi, pi]``.

    Args:
        angle: a tensor (any shape and floating dtype; differentiable, gradient 1) or an
            array-like (returned as float64).

    Returns:
        The same shape; ``pi`` and ``-pi`` both map to ``pi``.
    """
    if isinstance(angle, Tensor):
        wrapped = torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
        return torch.where(wrapped <= -math.pi, wrapped + 2 * math.pi, wrapped)
    a = np.asarray(angle, dtype=np.float64)
    return np.asarray(np.pi - np.mod(np.pi - a, 2.0 * np.pi), dtype=np.float64)


def _pose_broadcast(points: _A, origin: _A, yaw: _A) -> tuple[_A, _A, _A]:
    """Reshape ``origin`` ``(..., 2)`` and ``yaw`` ``(...)`` to broadcast over ``points``."""
    lead = origin.ndim - 1
    extra = points.ndim - 1 - lead
    if extra < 0 or tuple(points.shape[:lead]) != tuple(origin.shape[:lead]):
        raise ValueError(
            f"points: expected shape {tuple(origin.shape[:lead])} + (..., 2) to match origin "
            f"{tuple(origin.shape)}, got {tuple(points.shape)}"
        )
    if tuple(yaw.shape) != tuple(origin.shape[:lead]):
        raise ValueError(
            f"yaw: expected shape {tuple(origin.shape[:lead])}, got {tuple(yaw.shape)}"
        )
    o = origin.reshape(*origin.shape[:lead], *([1] * extra), 2)
    y = yaw.reshape(*yaw.shape, *([1] * extra))
    return points, o, y


def to_world(points: _A, origin: _A, yaw: _A) -> _A:
    """Map agent-frame points to world coordinates: ``x_world = R(yaw) x_agent + origin``.

    Works on numpy arrays and torch tensors alike (computed in the promoted dtype of the
    inputs: pass float64 ``origin``/``yaw`` for exact round trips in city coordinates).

    Args:
        points: ``(*P, ..., 2)`` agent-frame points, metres, e.g. predictions ``(B, M, T, 2)``.
        origin: ``(*P, 2)`` world position of each frame's origin, e.g. ``(B, 2)`` or ``(2,)``.
        yaw: ``(*P,)`` world heading of each frame's +x axis, radians.

    Returns:
        ``(*P, ..., 2)`` world points.

    Raises:
        ValueError: if the leading shapes of ``points``, ``origin`` and ``yaw`` disagree.
    """
    p, o, y = _pose_broadcast(points, origin, yaw)
    if isinstance(p, Tensor):
        c, s = torch.cos(y), torch.sin(y)
        x, z = p[..., 0], p[..., 1]
        return torch.stack([c * x - s * z + o[..., 0], s * x + c * z + o[..., 1]], -1)
    c_n, s_n = np.cos(y), np.sin(y)
    x_n, z_n = p[..., 0], p[..., 1]
    return np.stack([c_n * x_n - s_n * z_n + o[..., 0], s_n * x_n + c_n * z_n + o[..., 1]], -1)


def to_agent(points: _A, origin: _A, yaw: _A) -> _A:
    """Map world points to the agent frame: ``x_agent = R(-yaw) (x_world - origin)``.

    The inverse of :func:`to_world`; same shapes and types.
    """
    p, o, y = _pose_broadcast(points, origin, yaw)
    if isinstance(p, Tensor):
        c, s = torch.cos(y), torch.sin(y)
        dx, dy = p[..., 0] - o[..., 0], p[..., 1] - o[..., 1]
        return torch.stack([c * dx + s * dy, -s * dx + c * dy], -1)
    c_n, s_n = np.cos(y), np.sin(y)
    dx_n, dy_n = p[..., 0] - o[..., 0], p[..., 1] - o[..., 1]
    return np.stack([c_n * dx_n + s_n * dy_n, -s_n * dx_n + c_n * dy_n], -1)


def rotate(vectors: NDArray[np.floating], yaw: float) -> NDArray[np.float64]:
    """Express world vectors ``(..., 2)`` (velocities, directions) in a frame whose +x is ``yaw``.

    The rotation part of :func:`to_agent` (no translation) for one frame: ``R(-yaw) v``.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack(
        [c * vectors[..., 0] + s * vectors[..., 1], -s * vectors[..., 0] + c * vectors[..., 1]],
        -1,
    )


def agent_frame_transform(origin: Tensor, yaw: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`to_agent` as a rigid motion: rotation ``(B, 2, 2)`` and translation ``(B, 2)``.

    ``x_agent = rotation @ x_world + translation``, for map containers that transform many
    tensors with one matrix.

    Args:
        origin: ``(B, 2)`` world positions of the frames' origins.
        yaw: ``(B,)`` world headings of their +x axes, radians.
    """
    c, s = torch.cos(yaw), torch.sin(yaw)
    rotation = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)
    translation = -(rotation @ origin.unsqueeze(-1)).squeeze(-1)
    return rotation, translation
