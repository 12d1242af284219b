"""Reductions of the losses over modes and scenes: ``"none"``, ``"sum"`` and ``"mean"``."""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

__all__ = ["REDUCTIONS", "Reduction", "check_reduction", "reduce"]

Reduction = Literal["none", "mean", "sum"]
REDUCTIONS = ("none", "mean", "sum")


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
