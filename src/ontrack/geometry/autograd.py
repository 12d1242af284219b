"""Autograd glue for kernels that return their own gradient.

A compiled kernel (numba, Triton) computes a value and its gradient in one pass; these helpers
hand both to autograd without recording a graph. The geometry operations use them, and so can
other packages' kernels (the compiled mode diversity of :mod:`ontrack.losses.diversity`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

#: ``kernel(points, *args) -> (values, gradient, *extras)``: ``gradient`` has the shape of
#: ``values`` followed by the trailing dimensions of the point(s) each value depends on.
Kernel = Callable[..., tuple[Tensor, ...]]

#: ``kernel(*inputs, *args) -> (values, gradients, *extras)``: one gradient per input, each of
#: the shape of ``values`` followed by the trailing dimensions of that input.
MultiKernel = Callable[..., tuple[Any, ...]]


def with_precomputed_gradient(kernel: Kernel, points: Tensor, *args: Any) -> tuple[Tensor, ...]:
    """``(values, *extras)`` of ``kernel``, with ``values`` differentiable w.r.t. ``points``.

    The kernel computes the gradient together with the values (no graph is recorded); the
    backward pass is one broadcast product. ``extras`` (masks, indices) are not differentiable,
    nor are ``args``.
    """

    def one_input(*call: Any) -> tuple[Any, ...]:
        values, gradient, *extras = kernel(*call)
        return (values, (gradient,), *extras)

    return with_precomputed_gradients(one_input, (points,), *args)


def with_precomputed_gradients(
    kernel: MultiKernel, inputs: tuple[Tensor, ...], *args: Any
) -> tuple[Tensor, ...]:
    """:func:`with_precomputed_gradient` for a kernel of several differentiable inputs.

    Args:
        kernel: called as ``kernel(*inputs, *args)``; returns ``(values, gradients, *extras)``
            with ``gradients`` a tuple of one gradient per input (shape of ``values`` followed
            by the input's trailing dimensions).
        inputs: the tensors ``values`` is differentiable with respect to.
        args: passed on, not differentiated.

    Returns:
        ``(values, *extras)``.
    """
    return _PrecomputedGradient.apply(kernel, len(inputs), *inputs, *args)  # type: ignore[no-untyped-call,no-any-return]


class _PrecomputedGradient(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, kernel: MultiKernel, count: int, *call: Any) -> tuple[Tensor, ...]:
        values, gradients, *extras = kernel(*call)
        ctx.save_for_backward(*gradients)
        ctx.mark_non_differentiable(*extras)
        ctx.arguments = len(call) - count
        return (values, *extras)

    @staticmethod
    def backward(ctx: Any, grad_values: Tensor, *_: Tensor) -> tuple[Tensor | None, ...]:
        grads = []
        for gradient in ctx.saved_tensors:
            trailing = (1,) * (gradient.dim() - grad_values.dim())
            grads.append(grad_values.reshape(*grad_values.shape, *trailing) * gradient)
        return (None, None, *grads, *([None] * ctx.arguments))
