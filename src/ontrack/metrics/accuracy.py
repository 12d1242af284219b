"""Accuracy metrics of multi-modal predictions against the ground truth (metres).

Each public function returns a ``(B,)`` tensor, 0 for a sample without a valid ground-truth
step or a valid mode. The ``*_of`` forms take :class:`DisplacementErrors` computed once, so that
:func:`~ontrack.metrics.compute_metrics` shares them between metrics.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
from torch import Tensor

from ontrack._validation import check_mask, check_prediction, check_probabilities, check_tensor
from ontrack.geometry import safe_norm
from ontrack.metrics.config import DEFAULT_MISS_THRESHOLD_M

__all__ = [
    "DisplacementErrors",
    "brier_min_fde",
    "brier_of",
    "displacement_errors",
    "min_ade",
    "min_ade_of",
    "min_fde",
    "min_fde_of",
    "miss_of",
    "miss_rate",
]

MissVariant = Literal["final", "max"]


class DisplacementErrors(NamedTuple):
    """Displacements of every mode with the validity the accuracy metrics share.

    Attributes:
        error: ``(B, M, T)`` distance between each predicted point and the ground truth, metres.
        steps: ``(B, T)`` valid ground-truth steps.
        modes: ``(B, M)`` modes that count.
        valid: ``(B,)`` samples with a valid step and a valid mode.
    """

    error: Tensor
    steps: Tensor
    modes: Tensor
    valid: Tensor


def displacement_errors(
    pred: Tensor, gt: Tensor, gt_valid: Tensor | None, mode_valid: Tensor | None
) -> DisplacementErrors:
    """Validate the accuracy inputs and compute the displacements.

    Raises:
        ValueError: naming the argument, for a wrong shape or dtype, NaN values, or ``gt`` whose
            batch or horizon differs from ``pred``'s.
    """
    check_prediction(pred, None)
    check_tensor("gt", gt, ndim=3, last_dim=2)
    B, M, T, _ = pred.shape
    if tuple(gt.shape[:2]) != (B, T):
        raise ValueError(f"gt: expected shape ({B}, {T}, 2) to match pred, got {tuple(gt.shape)}")
    steps = check_mask("gt_valid", gt_valid, (B, T), pred.device)
    modes = check_mask("mode_valid", mode_valid, (B, M), pred.device)
    error = safe_norm(pred - gt.unsqueeze(1).to(pred.dtype))
    sample_valid = steps.any(1) & modes.any(1)
    return DisplacementErrors(error, steps, modes, sample_valid)


def _last_valid_step(steps: Tensor) -> Tensor:
    """``(B,)`` index of the last valid step (0 when none)."""
    T = steps.shape[1]
    positions = torch.arange(T, device=steps.device).expand_as(steps)
    return torch.where(steps, positions, -1).amax(1).clamp_min(0)


def _final_errors(error: Tensor, steps: Tensor) -> Tensor:
    """``(B, M)`` displacement at the last valid ground-truth step."""
    last = _last_valid_step(steps)
    return error.gather(2, last.view(-1, 1, 1).expand(-1, error.shape[1], 1)).squeeze(2)


def _min_over_modes(values: Tensor, modes: Tensor) -> tuple[Tensor, Tensor]:
    masked = torch.where(modes, values, torch.inf)
    best, index = masked.min(1)
    return torch.where(torch.isfinite(best), best, 0.0), index


def min_ade(
    pred: Tensor, gt: Tensor, gt_valid: Tensor | None = None, mode_valid: Tensor | None = None
) -> Tensor:
    """Minimum over modes of the average displacement error (metres).

    Args:
        pred: ``(B, M, T, 2)`` predictions.
        gt: ``(B, T, 2)`` ground truth in the same frame.
        gt_valid: optional ``(B, T)`` ground-truth validity; the average runs over valid steps.
        mode_valid: optional ``(B, M)`` modes that count.

    Returns:
        ``(B,)``; 0 for samples without a valid step or mode.
    """
    return min_ade_of(displacement_errors(pred, gt, gt_valid, mode_valid))


def min_ade_of(e: DisplacementErrors) -> Tensor:
    """:func:`min_ade` of computed displacements."""
    w = e.steps.unsqueeze(1).to(e.error.dtype)
    ade = (e.error * w).sum(2) / w.sum(2).clamp_min(1)
    return _min_over_modes(ade, e.modes)[0]


def min_fde(
    pred: Tensor, gt: Tensor, gt_valid: Tensor | None = None, mode_valid: Tensor | None = None
) -> Tensor:
    """Minimum over modes of the displacement at the last valid ground-truth step (metres)."""
    return min_fde_of(displacement_errors(pred, gt, gt_valid, mode_valid))


def min_fde_of(e: DisplacementErrors) -> Tensor:
    """:func:`min_fde` of computed displacements."""
    return _min_over_modes(_final_errors(e.error, e.steps), e.modes)[0]


def miss_rate(
    pred: Tensor,
    gt: Tensor,
    threshold: float = DEFAULT_MISS_THRESHOLD_M,
    gt_valid: Tensor | None = None,
    mode_valid: Tensor | None = None,
    *,
    variant: str = "final",
) -> Tensor:
    """Per-sample miss indicator (1.0 = miss); its batch mean is the miss rate.

    Args:
        pred: ``(B, M, T, 2)``.
        gt: ``(B, T, 2)``.
        threshold: metres.
        gt_valid: optional ``(B, T)``.
        mode_valid: optional ``(B, M)``.
        variant: ``"final"`` (Argoverse: the best-FDE mode's final error exceeds ``threshold``)
            or ``"max"`` (nuScenes: every mode's largest pointwise error over valid steps
            exceeds ``threshold``).
    """
    if variant not in ("final", "max"):
        raise ValueError(f"variant: expected 'final' or 'max', got {variant!r}")
    errors = displacement_errors(pred, gt, gt_valid, mode_valid)
    return miss_of(errors, threshold, "final" if variant == "final" else "max")


def miss_of(e: DisplacementErrors, threshold: float, variant: MissVariant) -> Tensor:
    """:func:`miss_rate` of computed displacements."""
    if variant == "final":
        per_mode = _final_errors(e.error, e.steps)
    else:
        per_mode = torch.where(e.steps.unsqueeze(1), e.error, 0.0).amax(2)
    return (_min_over_modes(per_mode, e.modes)[0] > threshold).to(e.error.dtype)


def brier_min_fde(
    pred: Tensor,
    gt: Tensor,
    prob: Tensor,
    gt_valid: Tensor | None = None,
    mode_valid: Tensor | None = None,
) -> Tensor:
    """The minFDE plus ``(1 - p)^2`` for the probability ``p`` of the best-FDE mode.

    Args:
        pred: ``(B, M, T, 2)``.
        gt: ``(B, T, 2)``.
        prob: ``(B, M)`` mode probabilities (not renormalised), finite and >= 0.
        gt_valid: optional ``(B, T)``.
        mode_valid: optional ``(B, M)``.

    Raises:
        ValueError: for a negative or non-finite probability, or a shape other than ``(B, M)``.
    """
    return brier_of(displacement_errors(pred, gt, gt_valid, mode_valid), prob)


def brier_of(e: DisplacementErrors, prob: Tensor) -> Tensor:
    """:func:`brier_min_fde` of computed displacements."""
    check_probabilities("prob", prob, tuple(e.modes.shape))
    best, index = _min_over_modes(_final_errors(e.error, e.steps), e.modes)
    p = prob.to(e.error.dtype).gather(1, index.unsqueeze(1)).squeeze(1)
    return best + (1 - p) ** 2
