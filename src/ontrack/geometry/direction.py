"""Direction costs: the distance-plus-heading minimum of every point over centreline points.

The cost of a point ``p`` with heading ``gamma`` against an element (a centreline point) ``c``
with heading ``theta`` is ``max(|p - c| - dead_zone, 0) + defined * max(|wrap(theta - gamma)| -
margin, 0)``: the built-in :class:`~ontrack.geometry.HeadingTerm` cost model of the search.
:func:`direction_costs` gives its minimum per point on every backend; :func:`direction_sums`
gives its sum over each trajectory, headings from the steps included, in one compiled pass
where the backend has one.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ontrack.geometry._numba_kernels import numba_direction_costs, numba_direction_sums
from ontrack.geometry.autograd import with_precomputed_gradient
from ontrack.geometry.backends import Backend, ResolvedBackend, resolve_backend
from ontrack.geometry.cost_models import HeadingTerm
from ontrack.geometry.frames import wrap_angle
from ontrack.geometry.search import gather_elements, nearest_elements
from ontrack.geometry.segments import safe_norm

__all__ = ["DirectionCosts", "direction_costs", "direction_sums"]


class DirectionCosts(NamedTuple):
    """Result of :func:`direction_costs`.

    Attributes:
        cost: ``(B, P)`` the minimum (0 where not ``found``), differentiable w.r.t. the points
            and their headings.
        found: ``(B, P)`` valid points of scenes that have valid elements.
        element: ``(B, P)`` index of the minimising element (0 where not found).
    """

    cost: Tensor
    found: Tensor
    element: Tensor


def direction_costs(
    points: Tensor,
    heading: Tensor,
    heading_defined: Tensor,
    point_mask: Tensor,
    elements: Tensor,
    element_heading: Tensor,
    element_mask: Tensor,
    *,
    dead_zone: float,
    margin: float,
    backend: Backend = "auto",
) -> DirectionCosts:
    """The direction cost's minimum over the elements, per point (module docstring).

    On the numba and triton backends one kernel searches and returns the minimum with its
    gradient w.r.t. ``(x, y, heading)``; on the torch backend the search is followed by the
    winner's cost in tensor operations. Both give the same values and gradients.

    Args:
        points: ``(B, P, 2)`` query points, metres.
        heading: ``(B, P)`` their headings, radians (differentiated).
        heading_defined: ``(B, P)`` points that have a heading (the others pay distance only).
        point_mask: ``(B, P)`` validity of the points.
        elements: ``(B, E, 2)`` the element points.
        element_heading: ``(B, E)`` their headings, radians.
        element_mask: ``(B, E)`` their validity.
        dead_zone: metres of free distance.
        margin: radians of free heading deviation.
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"triton"``.

    Returns:
        :class:`DirectionCosts`.
    """
    chosen = resolve_backend(backend, points.device)
    if chosen == "torch":
        term = HeadingTerm(heading.detach(), heading_defined, element_heading, margin)
        index, found = nearest_elements(
            points,
            point_mask,
            elements,
            elements,
            element_mask,
            dead_zone=dead_zone,
            heading=term,
            backend="torch",
        )
        yaw = gather_elements(element_heading, index)
        yaw_error = torch.where(heading_defined, wrap_angle(yaw - heading).abs(), 0.0)
        position = torch.relu(safe_norm(points - gather_elements(elements, index)) - dead_zone)
        cost = torch.where(found, position + torch.relu(yaw_error - margin), 0.0)
        return DirectionCosts(cost, found, index)
    # The heading's share of the gradient goes back through ``state`` to whatever made it.
    state = torch.cat([points, heading.unsqueeze(-1)], -1)
    cost, found, index = with_precomputed_gradient(
        _fused_direction_costs,
        state,
        point_mask,
        heading_defined,
        elements,
        element_heading,
        element_mask,
        dead_zone,
        margin,
        chosen,
    )
    return DirectionCosts(cost, found, index)


def _fused_direction_costs(
    state: Tensor,
    point_mask: Tensor,
    heading_defined: Tensor,
    elements: Tensor,
    element_heading: Tensor,
    element_mask: Tensor,
    dead_zone: float,
    margin: float,
    backend: ResolvedBackend,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``cost``, its gradient w.r.t. ``state`` ``(B, P, 3)``, ``found`` and ``index``."""
    if backend == "numba":
        return numba_direction_costs(
            state,
            point_mask,
            heading_defined,
            elements,
            element_mask,
            element_heading,
            dead_zone,
            margin,
        )
    from ontrack.geometry._triton_kernels import triton_direction_costs

    return triton_direction_costs(
        state,
        point_mask,
        heading_defined,
        elements,
        elements,
        element_mask,
        element_heading,
        dead_zone,
        margin,
    )


def direction_sums(
    pred: Tensor,
    valid: Tensor,
    start: Tensor | None,
    elements: Tensor,
    element_heading: Tensor,
    element_mask: Tensor,
    *,
    min_step: float,
    dead_zone: float,
    margin: float,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor] | None:
    """The direction cost summed over each trajectory, from one compiled pass, if there is one.

    The headings are those of the steps (:func:`ontrack.losses.step_headings`: the step into
    each point, from ``start`` for the first point, else the second step's; none for a step
    shorter than ``min_step`` or with an invalid end); the pass computes them, the search, the
    hinges, the sum over time and the gradient w.r.t. ``pred``. ``start`` gets no gradient.

    Args:
        pred: ``(B, M, T, 2)`` trajectories, metres.
        valid: ``(B, M, T)`` validity of their points.
        start: optional ``(B, 2)`` positions before the first step.
        elements: ``(B, E, 2)`` the element points.
        element_heading: ``(B, E)`` their headings, radians.
        element_mask: ``(B, E)`` their validity.
        min_step: shortest step, metres, that defines a heading.
        dead_zone: metres of free distance.
        margin: radians of free heading deviation.
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"triton"``.

    Returns:
        ``sums`` ``(B, M)`` (differentiable w.r.t. ``pred``) and ``valid`` ``(B, M)`` (some
        point of the trajectory found an element); None where the backend has no such pass
        (only ``"numba"`` has): then sum :func:`direction_costs` of the step headings.
    """
    if resolve_backend(backend, pred.device) != "numba":
        return None
    sums, found = with_precomputed_gradient(
        numba_direction_sums,
        pred,
        valid,
        None if start is None else start.detach(),
        min_step,
        elements,
        element_mask,
        element_heading,
        dead_zone,
        margin,
    )
    return sums, found
