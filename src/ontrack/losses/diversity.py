"""Mode-diversity loss: spread the feasible modes apart."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ontrack._validation import check_mask, check_prediction
from ontrack.geometry import resolve_backend, safe_norm, with_precomputed_gradients
from ontrack.losses._diversity_kernel import numba_diversity
from ontrack.losses.config import PAPER_MARGINS
from ontrack.losses.reduction import Reduction, check_reduction, reduce


def feasible_modes(
    offroad_per_mode: Tensor, threshold: float = PAPER_MARGINS.feasibility_threshold
) -> Tensor:
    """Modes whose offroad score (``offroad_loss(..., reduction="none")``) is below ``threshold``.

    Args:
        offroad_per_mode: ``(B, M)`` offroad loss per mode, metre-steps.
        threshold: largest accepted score (the paper's default 2.0).

    Returns:
        ``(B, M)`` bool, detached (feasibility is a selection, not a differentiable quantity).
    """
    return offroad_per_mode.detach() < threshold


def feasibility_gate(
    offroad_per_mode: Tensor, threshold: float = PAPER_MARGINS.feasibility_threshold
) -> Tensor:
    """The feasibility gate as a barrier: the paper's indicator, with a gradient at the edge.

    The value is exactly :func:`feasible_modes` as 0. / 1. (the paper's indicator, so the
    diversity it gates is the paper's number). The gradient is that of the ramp
    ``clamp(1 - s / threshold, 0, 1)`` of the offroad score ``s`` (straight-through): a mode in
    the band ``0 < s < threshold`` (inside the offroad margin or just outside the area) feels
    ``-1 / threshold`` per metre-step, so each of its pairs pulls it back toward the road with
    the pair's distance as the force. With the detached indicator alone, nothing in the
    diversity term stops a mode from being pushed across the threshold (after which it no longer
    counts and nothing pulls it back: a ratchet that moved modes off the road in fine-tuning).

    Args:
        offroad_per_mode: ``(B, M)`` offroad loss per mode, metre-steps, with its gradient.
        threshold: largest accepted score (the paper's default 2.0), > 0.

    Returns:
        ``(B, M)`` in the dtype of ``offroad_per_mode``, values exactly 0 or 1.

    Raises:
        ValueError: for a threshold that is not > 0.
    """
    if not threshold > 0:
        raise ValueError(f"threshold: expected a number > 0, got {threshold}")
    indicator = feasible_modes(offroad_per_mode, threshold).to(offroad_per_mode.dtype)
    ramp = (1.0 - offroad_per_mode / threshold).clamp(0.0, 1.0)
    return indicator + (ramp - ramp.detach())


#: Most ``B x M_i x M x T`` pair-steps that :func:`pairwise_mode_distance` materialises at once
#: (2^22: about 32 MB per float64 intermediate). The training sizes (B = 128, M = 6, T = 60:
#: 276k) fit in one piece; 500 modes over a batch of 64 would have needed ~15 GB per tensor.
PAIR_CHUNK_ELEMENTS = 1 << 22

#: Input dtypes of the compiled CPU pass (half precision takes the tensor operations).
_COMPILED_DTYPES = (torch.float32, torch.float64)


def pairwise_mode_distance(pred: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Time-averaged distance between every two modes.

    Memory is bounded whatever ``M``: the pairs are computed for a block of first modes at a
    time, at most :data:`PAIR_CHUNK_ELEMENTS` pair-steps per block, and only the ``(B, M, M)``
    result is kept (the values are those of the all-pairs form, block by block).

    Args:
        pred: ``(B, M, T, 2)``.
        valid: ``(B, M, T)`` validity.

    Returns:
        ``distance`` ``(B, M, M)``: mean over the steps valid in both modes of
        ``|y_i(t) - y_j(t)|`` (gradient 0, not NaN, where two modes coincide), and ``pair_valid``
        ``(B, M, M)``: the two modes share at least one valid step.
    """
    B, M, T = pred.shape[:3]
    block = max(1, PAIR_CHUNK_ELEMENTS // max(1, B * M * T))
    means, shared = [], []
    for lo in range(0, M, block) if M else [0]:
        first, first_valid = pred[:, lo : lo + block], valid[:, lo : lo + block]
        diff = first.unsqueeze(2) - pred.unsqueeze(1)
        both = first_valid.unsqueeze(2) & valid.unsqueeze(1)
        dist = torch.where(both, safe_norm(diff), 0.0)
        steps = both.sum(-1)
        means.append(dist.sum(-1) / steps.clamp_min(1).to(pred.dtype))
        shared.append(steps > 0)
    if len(means) == 1:
        return means[0], shared[0]
    return torch.cat(means, 1), torch.cat(shared, 1)


def diversity_loss(
    pred: Tensor,
    feasible: Tensor | None = None,
    *,
    valid: Tensor | None = None,
    max_distance: float | None = None,
    reduction: Reduction = "none",
) -> Tensor:
    """Mode diversity: sum over feasible mode pairs ``i < j`` of ``mean_t |y_i(t) - y_j(t)|``.

    Larger is more diverse, so it enters an objective with a negative sign. It is unbounded above:
    on its own it would push modes apart without limit. It is kept in check by (1) the
    feasibility gate (a mode that leaves the road stops counting, see :func:`feasible_modes`),
    (2) applying it by fine-tuning a trained model with a small weight next to the model's own
    loss, and optionally (3) ``max_distance``, which caps each pair's contribution (no gradient
    beyond the cap).

    Args:
        pred: ``(B, M, T, 2)`` predicted positions.
        feasible: optional ``(B, M)``: bool, the modes that count (default: all); or floating
            weights in ``[0, 1]`` (e.g. :func:`feasibility_gate`), a pair counted with the
            product of its two weights (gradient through the weights kept).
        valid: optional boolean mask broadcastable to ``(B, M, T)``; a pair is averaged over the
            steps valid in both modes; a masked-out mode never counts.
        max_distance: optional cap, metres, on each pair's time-averaged distance.
        reduction: ``"none"`` -> ``(B,)``; ``"sum"``; ``"mean"`` over scenes with at least one
            valid mode.

    Returns:
        The diversity, metres (summed over pairs).
    """
    check_reduction(reduction)
    pred, mask = check_prediction(pred, valid)
    return checked_diversity(pred, mask, feasible, max_distance, reduction)


def checked_diversity(
    pred: Tensor,
    mask: Tensor,
    feasible: Tensor | None,
    max_distance: float | None,
    reduction: Reduction,
) -> Tensor:
    """:func:`diversity_loss` of checked predictions: ``mask`` is their ``(B, M, T)`` validity.

    The combined objective checks the predictions once for its terms; ``feasible`` and
    ``max_distance`` are checked here.
    """
    B, M = pred.shape[:2]
    weight: Tensor | None = None
    if feasible is not None and feasible.is_floating_point():
        if tuple(feasible.shape) != (B, M):
            raise ValueError(f"feasible: expected shape {(B, M)}, got {tuple(feasible.shape)}")
        weight = feasible.to(pred.dtype)
        feasible = None
    feasible = check_mask("feasible", feasible, (B, M), pred.device)
    if max_distance is not None and not max_distance > 0:
        raise ValueError(f"max_distance: expected a positive number, got {max_distance}")
    scene_valid = mask.any(-1).any(-1)
    if resolve_backend("auto", pred.device) == "numba" and pred.dtype in _COMPILED_DTYPES:
        # One compiled pass: the pairs, the gate weights and both gradients.
        (per_scene,) = with_precomputed_gradients(
            numba_diversity,
            (pred, pred.new_ones(B, M) if weight is None else weight),
            mask,
            feasible,
            max_distance,
        )
        return reduce(per_scene, scene_valid, reduction)
    distance, pair_valid = pairwise_mode_distance(pred, mask)
    if max_distance is not None:
        distance = distance.clamp_max(max_distance)
    upper = torch.ones(M, M, dtype=torch.bool, device=pred.device).triu(1)
    counts = pair_valid & upper & feasible.unsqueeze(2) & feasible.unsqueeze(1)
    if weight is not None:
        distance = distance * weight.unsqueeze(2) * weight.unsqueeze(1)
    per_scene = torch.where(counts, distance, 0.0).sum((1, 2))
    return reduce(per_scene, scene_valid, reduction)


class DiversityLoss(nn.Module):
    """Module form of :func:`diversity_loss` (returns the diversity; negate it in an objective)."""

    def __init__(self, max_distance: float | None = None, reduction: Reduction = "mean") -> None:
        super().__init__()
        check_reduction(reduction)
        self.max_distance = max_distance
        self.reduction: Reduction = reduction

    def forward(
        self, pred: Tensor, feasible: Tensor | None = None, *, valid: Tensor | None = None
    ) -> Tensor:
        """See :func:`diversity_loss`."""
        return diversity_loss(
            pred,
            feasible,
            valid=valid,
            max_distance=self.max_distance,
            reduction=self.reduction,
        )
