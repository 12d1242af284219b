"""Input checks shared by every layer: clear errors that name the argument and what was expected."""

from __future__ import annotations

import math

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
    bound: float | None = None,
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
        bound: if given, require ``|element| <= bound`` (e.g.
            :data:`ontrack._limits.COORDINATE_RANGE`); the message names the first element
            beyond it. Checked like ``finite`` (see :func:`set_checks`).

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
    if finite and value.is_floating_point() and _CHECKS.enabled:
        if value.device.type == "cpu":
            if not all_finite(value):
                raise ValueError(f"{name}: contains NaN or infinite values")
        elif value.numel():
            # No host synchronisation off the CPU: the device checks and fails later.
            torch._assert_async(
                torch.isfinite(value).all(), f"{name}: contains NaN or infinite values"
            )
    if bound is not None and _CHECKS.enabled and value.numel():
        _check_bound(name, value, bound)
    return value


def _check_bound(name: str, value: Tensor, bound: float) -> None:
    magnitude = value.detach().abs()
    if value.device.type != "cpu":
        # No host synchronisation off the CPU (as the finite check).
        torch._assert_async(
            magnitude.amax() <= bound, f"{name}: a value beyond +-{bound:g} (COORDINATE_RANGE)"
        )
        return
    if float(magnitude.amax()) <= bound:
        return
    flat = int(torch.argmax((magnitude > bound).flatten().to(torch.uint8)))
    index = tuple(int(i) for i in torch.unravel_index(torch.tensor(flat), value.shape))
    raise ValueError(
        f"{name}: value {float(value.flatten()[flat]):.6g} at index {index} is beyond "
        f"+-{bound:g} m (COORDINATE_RANGE: coordinates are expected in the agent frame, "
        "relative to the sample's origin)"
    )


def check_probabilities(name: str, prob: Tensor, shape: tuple[int, ...]) -> Tensor:
    """Validate mode probabilities: floating, ``shape``, finite and never negative.

    Raises:
        ValueError: naming ``name`` and the first negative value, or the expected shape.
    """
    check_tensor(name, prob, ndim=len(shape))
    if tuple(prob.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(prob.shape)}")
    if _CHECKS.enabled and prob.numel():
        if prob.device.type != "cpu":
            torch._assert_async((prob >= 0).all(), f"{name}: negative probability")
        elif bool((prob < 0).any()):
            flat = int(torch.argmax((prob < 0).flatten().to(torch.uint8)))
            index = tuple(int(i) for i in torch.unravel_index(torch.tensor(flat), prob.shape))
            raise ValueError(
                f"{name}: negative probability {float(prob.flatten()[flat]):.6g} at index "
                f"{index} (mode probabilities are >= 0)"
            )
    return prob


class _Checks:
    """Process-wide switch of the data-dependent input checks (see :func:`set_checks`)."""

    enabled = True


_CHECKS = _Checks()


def set_checks(enabled: bool) -> bool:
    """Turn the finite-value checks of the losses, metrics and map queries on or off.

    Shape, dtype and batch-size checks always run (they cost nothing). The finite check looks
    at the values: on CPU it raises ``ValueError`` naming the tensor; on CUDA it is asynchronous
    (``torch._assert_async``: no host synchronisation, but a bad value fails at a later CUDA
    call with a device-side assertion that ends the CUDA context). Training loops that want no
    device-side check at all call ``ontrack.set_checks(False)``; the default is on.

    Args:
        enabled: the new setting.

    Returns:
        The previous setting (to restore it).
    """
    previous = _CHECKS.enabled
    _CHECKS.enabled = bool(enabled)
    return previous


def checks_enabled() -> bool:
    """Whether the finite-value checks run (see :func:`set_checks`)."""
    return _CHECKS.enabled


def all_finite(value: Tensor) -> bool:
    """Whether every element of a floating tensor is finite (no NaN, no inf).

    One float64 sum decides in the common case: any NaN or inf makes it non-finite, and a sum of
    finite float32 / float16 values cannot overflow float64. Only a non-finite sum (a bad value,
    or float64 values near the overflow limit) runs the elementwise check.
    """
    if value.numel() == 0:
        return True
    if math.isfinite(float(value.detach().sum(dtype=torch.float64))):
        return True
    return bool(torch.isfinite(value).all())


#: Prediction dtypes that the map queries compute in the map's dtype instead (mixed precision).
LOW_PRECISION = (torch.float16, torch.bfloat16)


def to_map_dtype(name: str, value: Tensor, map_dtype: torch.dtype, what: str) -> Tensor:
    """``value`` in the dtype of a map, for the geometry; errors on any other mismatch.

    Mixed precision: float16 / bfloat16 values (a model under ``torch.autocast``) are cast to
    the map's float32 / float64 so that distances and their gradients are computed at the map's
    precision; the cast is differentiable, so gradients return to ``value`` in its own dtype. Any
    other dtype mismatch (float64 values on a float32 map, or the reverse) is an error: silently
    dropping float64 precision would hide a bug.

    Raises:
        ValueError: naming ``name`` and ``what`` when the dtypes differ otherwise.
    """
    if value.dtype == map_dtype:
        return value
    if value.dtype in LOW_PRECISION and map_dtype in (torch.float32, torch.float64):
        return value.to(map_dtype)
    raise ValueError(
        f"{name}: dtype {value.dtype} differs from {what}'s {map_dtype}; "
        "move the map with .to(dtype=...)"
    )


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


def check_prediction(pred: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor]:
    """Validate predicted trajectories ``pred`` ``(B, M, T, 2)``; expand ``valid`` to ``(B, M, T)``.

    ``valid`` may be any boolean mask broadcastable to ``(B, M, T)``: ``(B, 1, T)`` for time
    steps, ``(B, M, 1)`` for modes, or the full mask; None means every point.

    Raises:
        ValueError: naming ``pred`` or ``valid``, for a wrong shape, a non-floating dtype or NaN
            coordinates, or a mask that is not boolean or does not broadcast.
    """
    check_tensor("pred", pred, ndim=4, last_dim=2)
    mask = check_mask("valid", valid, tuple(pred.shape[:3]), pred.device)
    return pred, mask
