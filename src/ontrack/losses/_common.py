"""Shared argument checks and reductions of the losses and metrics."""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from ontrack._validation import check_mask, check_tensor

Reduction = Literal["none", "mean", "sum"]
REDUCTIONS = ("none", "mean", "sum")


def check_prediction(pred: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor]:
    """Validate ``pred`` ``(B, M, T, 2)`` and expand ``valid`` to ``(B, M, T)``.

    ``valid`` may be any boolean mask broadcastable to ``(B, M, T)``: ``(B, 1, T)`` for time
    steps, ``(B, M, 1)`` for modes, or the full mask.
    """
    check_tensor("pred", pred, ndim=4, last_dim=2)
    mask = check_mask("valid", valid, tuple(pred.shape[:3]), pred.device)
    return pred, mask


def check_reduction(reduction: str) -> None:
    """Raise a ValueError for an unknown reduction."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction: expected one of {REDUCTIONS}, got {reduction!r}")


def reduce(values: Tensor, valid: Tensor, reduction: str) -> Tensor:
    """Reduce ``values`` over the entries where ``valid`` holds.

    ``"none"`` returns ``values`` with invalid entries set to 0; ``"sum"`` sums the valid ones;
    ``"mean"`` averages them and gives 0 (not NaN) when none is valid.
    """
    check_reduction(reduction)
    values = torch.where(valid, values, 0.0)
    if reduction == "none":
        return values
    total = values.sum()
    if reduction == "sum":
        return total
    return total / valid.sum().clamp_min(1).to(values.dtype)
