"""Autograd glue for kernels that return their own gradient."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

#: ``kernel(points, *args) -> (values, gradient, *extras)``: ``gradient`` has the shape of
#: ``values`` followed by the trailing dimensions of the point(s) each value depends on.
Kernel = Callable[..., tuple[Tensor, ...]]


def with_precomputed_gradient(kernel: Kernel, points: Tensor, *args: Any) -> tuple[Tensor, ...]:
    """``(values, *extras)`` of ``kernel``, with ``values`` differentiable w.r.t. ``points``.

    The kernel computes the gradient together with the values (no graph is recorded); the
    backward pass is one broadcast product. ``extras`` (masks, indices) are not differentiable,
    nor are ``args``.
    """
    return _PrecomputedGradient.apply(kernel, points, *args)  # type: ignore[no-untyped-call,no-any-return]


class _PrecomputedGradient(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, kernel: Kernel, points: Tensor, *args: Any) -> tuple[Tensor, ...]:
        values, gradient, *extras = kernel(points, *args)
        ctx.save_for_backward(gradient)
        ctx.mark_non_differentiable(*extras)
        ctx.arguments = len(args)
        return (values, *extras)

    @staticmethod
    def backward(ctx: Any, grad_values: Tensor, *_: Tensor) -> tuple[Tensor | None, ...]:
        (gradient,) = ctx.saved_tensors
        trailing = (1,) * (gradient.dim() - grad_values.dim())
        grad_points = grad_values.reshape(*grad_values.shape, *trailing) * gradient
        return (None, grad_points, *([None] * ctx.arguments))
