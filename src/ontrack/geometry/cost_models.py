"""The cost models of the nearest-element search: what "nearest" means for a point.

:func:`~ontrack.geometry.nearest_elements` minimises, per point, a cost of the form
``max(d - dead_zone, 0) + extra`` with ``d`` the point-segment distance. ``extra`` is 0 (the
Euclidean distance), the built-in :class:`HeadingTerm`, or the rest of any :data:`PairCost`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from torch import Tensor

__all__ = ["HeadingTerm", "PairCost"]


class HeadingTerm(NamedTuple):
    """Heading part of a cost: ``max(|wrap(segment_heading - point_heading)| - margin, 0)``.

    It is 0 for points whose heading is not ``defined``.

    Attributes:
        point_heading: ``(B, P)`` radians.
        point_defined: ``(B, P)`` bool.
        segment_heading: ``(B, E)`` radians.
        margin: free deviation, radians.
    """

    point_heading: Tensor
    point_defined: Tensor
    segment_heading: Tensor
    margin: float


#: ``pair_cost(dist_sq, point_flat, segment_flat) -> cost``: ``dist_sq`` is ``(N, g)`` squared
#: point-segment distances for ``N`` candidate pairs of ``g`` points each; ``point_flat`` ``(N, g)``
#: indexes the flattened ``(B * P)`` points and ``segment_flat`` ``(N, 1)`` the flattened
#: ``(B * E)`` segments, so a cost can gather per-point and per-segment features. Entries of
#: padding points are masked afterwards.
PairCost = Callable[[Tensor, Tensor, Tensor], Tensor]
