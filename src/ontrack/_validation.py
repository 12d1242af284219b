"""Input checks shared by every layer: clear errors that name the argument and what was expected."""

from __future__ import annotations

import torch
from torch import Tensor


def check_tensor(
    name: str,
    value: object,
    *,
    min_dim: int | None = None,
    ndim: int | None = None,
    last_dim: int | None = None,
    floating: bool = True,
    finite: bool = True,
) -> Tensor:
    """Validate a tensor argument and return it.

    Args:
        name: argument name used in the error message.
        value: the argument.
        min_dim: smallest allowed number of dimensions.
        ndim: exact number of dimensions.
        last_dim: required size of the last dimension.
        floating: require a floating dtype.
        finite: require every element to be finite (NaN / inf raise).

    Returns:
        The tensor itself.

    Raises:
        ValueError: naming ``name`` and what was expected.
    """
    if not isinstance(value, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    if ndim is not None and value.dim() != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {tuple(value.shape)}")
    if min_dim is not None and value.dim() < min_dim:
        raise ValueError(
            f"{name}: expected at least {min_dim} dimensions, got shape {tuple(value.shape)}"
        )
    if last_dim is not None and (value.dim() == 0 or value.shape[-1] != last_dim):
        raise ValueError(
            f"{name}: expected last dimension of size {last_dim}, got shape {tuple(value.shape)}"
        )
    if floating and not value.is_floating_point():
        raise ValueError(f"{name}: expected a floating dtype, got {value.dtype}")
    if finite and value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return value


def check_mask(
    name: str, mask: Tensor | None, shape: tuple[int, ...], device: torch.device
) -> Tensor:
    """Validate an optional boolean mask broadcastable to ``shape``; return it expanded.

    A missing mask means "all valid".

    Raises:
        ValueError: if the mask is not boolean or does not broadcast to ``shape``.
    """
    if mask is None:
        return torch.ones(shape, dtype=torch.bool, device=device)
    if not isinstance(mask, Tensor):
        raise ValueError(f"{name}: expected a boolean torch.Tensor, got {type(mask).__name__}")
    if mask.dtype != torch.bool:
        raise ValueError(f"{name}: expected dtype torch.bool, got {mask.dtype}")
    try:
        return mask.to(device).expand(shape)
    except RuntimeError as error:
        raise ValueError(
            f"{name}: shape {tuple(mask.shape)} does not broadcast to {shape}"
        ) from error


def check_same_batch(name: str, value: Tensor, batch: int, what: str) -> None:
    """Require ``value.shape[0] == batch``.

    Raises:
        ValueError: naming the argument and the batch size of ``what``.
    """
    if value.shape[0] != batch:
        raise ValueError(
            f"{name}: batch size {value.shape[0]} does not match the {batch} scenes of {what}"
        )
