"""Compiled CPU form of the mode diversity: the value and its gradients in one pass (numba).

The torch form (:func:`ontrack.losses.diversity.pairwise_mode_distance` and the gating around
it) takes about twenty small tensor operations forward and as many backward; at training sizes
(``B = 32, M = 6, T = 60``) those fixed costs are most of the time, while the arithmetic (36
pairs of 60 steps per scene) is microseconds. Arithmetic is float64 whatever the input dtype.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch
from torch import Tensor


@numba.njit(cache=True, nogil=True)
def _diversity_scenes(
    pred: np.ndarray,
    valid: np.ndarray,
    weight: np.ndarray,
    counted: np.ndarray,
    max_distance: float,
    out_value: np.ndarray,
    out_pred_gradient: np.ndarray,
    out_weight_gradient: np.ndarray,
) -> None:  # pragma: no cover - numba
    """Diversity per scene with its gradients w.r.t. the points and the mode weights."""
    B, M, T = valid.shape
    for b in range(B):
        total = 0.0
        for i in range(M):
            if not counted[b, i]:
                continue
            for j in range(i + 1, M):
                if not counted[b, j]:
                    continue
                steps = 0
                distance_sum = 0.0
                for t in range(T):
                    if valid[b, i, t] and valid[b, j, t]:
                        steps += 1
                        dx = np.float64(pred[b, i, t, 0]) - np.float64(pred[b, j, t, 0])
                        dy = np.float64(pred[b, i, t, 1]) - np.float64(pred[b, j, t, 1])
                        distance_sum += math.sqrt(dx * dx + dy * dy)
                if steps == 0:
                    continue
                mean = distance_sum / steps
                capped = mean > max_distance
                if capped:
                    mean = max_distance
                pair_weight = np.float64(weight[b, i]) * np.float64(weight[b, j])
                total += pair_weight * mean
                out_weight_gradient[b, i] += np.float64(weight[b, j]) * mean
                out_weight_gradient[b, j] += np.float64(weight[b, i]) * mean
                if capped:
                    continue
                scale = pair_weight / steps
                for t in range(T):
                    if valid[b, i, t] and valid[b, j, t]:
                        dx = np.float64(pred[b, i, t, 0]) - np.float64(pred[b, j, t, 0])
                        dy = np.float64(pred[b, i, t, 1]) - np.float64(pred[b, j, t, 1])
                        norm = math.sqrt(dx * dx + dy * dy)
                        if norm > 0.0:
                            gx = scale * dx / norm
                            gy = scale * dy / norm
                            out_pred_gradient[b, i, t, 0] += gx
                            out_pred_gradient[b, i, t, 1] += gy
                            out_pred_gradient[b, j, t, 0] -= gx
                            out_pred_gradient[b, j, t, 1] -= gy
        out_value[b] = total


def numba_diversity(
    pred: Tensor, weight: Tensor, valid: Tensor, counted: Tensor, max_distance: float | None
) -> tuple[Tensor, tuple[Tensor, Tensor]]:
    """Diversity per scene and its gradients, on CPU.

    ``sum over counted pairs i < j sharing a valid step of w_i w_j min(mean_t |y_i - y_j|,
    max_distance)``, the mean over the steps valid in both modes. The gradient of a pair's
    distance is 0 where the two modes coincide and beyond ``max_distance``.

    Args:
        pred: ``(B, M, T, 2)`` CPU tensor, float32 or float64.
        weight: ``(B, M)`` mode weights (ones for a plain count).
        valid: ``(B, M, T)`` bool.
        counted: ``(B, M)`` bool, the modes that take part.
        max_distance: optional cap, metres, on each pair's mean distance.

    Returns:
        ``value`` ``(B,)`` (dtype of ``pred``) and its gradients w.r.t. ``pred``
        ``(B, M, T, 2)`` and ``weight`` ``(B, M)``.
    """
    B, M, T, _ = pred.shape
    value = torch.zeros(B, dtype=torch.float64)
    pred_gradient = torch.zeros(B, M, T, 2, dtype=torch.float64)
    weight_gradient = torch.zeros(B, M, dtype=torch.float64)
    if B and M > 1 and T:
        _diversity_scenes(
            pred.detach().contiguous().numpy(),
            valid.contiguous().numpy(),
            weight.detach().to(pred.dtype).contiguous().numpy(),
            counted.contiguous().numpy(),
            math.inf if max_distance is None else float(max_distance),
            value.numpy(),
            pred_gradient.numpy(),
            weight_gradient.numpy(),
        )
    dtype = pred.dtype
    return value.to(dtype), (pred_gradient.to(dtype), weight_gradient.to(weight.dtype))
