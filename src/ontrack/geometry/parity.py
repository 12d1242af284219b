"""Exact even-odd (ray-casting) point-in-region test.

Used to orient rings when a drivable area is built and as an independent reference for the
nearest-edge sign rule of :func:`ontrack.signed_distance`. It is all-pairs (chunked), so it is
meant for construction time and tests, not for the training hot path.
"""

from __future__ import annotations

import torch
from torch import Tensor


def even_odd_contains(
    points: Tensor,
    starts: Tensor,
    ends: Tensor,
    edge_mask: Tensor | None = None,
    *,
    chunk: int = 1 << 22,
) -> Tensor:
    """Whether each point lies inside the even-odd fill of a set of edges.

    A ray from the point towards +x crosses edge ``(a, b)`` iff ``(a_y > p_y) != (b_y > p_y)`` and
    the crossing's x lies strictly right of ``p_x``. The half-open rule on y makes a ray through a
    vertex count once; horizontal edges never count. Points exactly on an edge may go either way.

    Args:
        points: ``(N, 2)`` query points.
        starts: ``(E, 2)`` edge starts (edges of closed rings; orientation does not matter).
        ends: ``(E, 2)`` edge ends.
        edge_mask: ``(N, E)`` or ``(E,)`` edges that count for each point (default all).
        chunk: largest number of point-edge pairs evaluated at once.

    Returns:
        ``(N,)`` bool, True inside.
    """
    n = points.shape[0]
    e = starts.shape[0]
    inside = torch.zeros(n, dtype=torch.bool, device=points.device)
    if n == 0 or e == 0:
        return inside
    rows = max(1, chunk // e)
    for r0 in range(0, n, rows):
        p = points[r0 : r0 + rows].unsqueeze(1)
        ay, by = starts[:, 1], ends[:, 1]
        straddles = (ay > p[..., 1]) != (by > p[..., 1])
        dy = torch.where(by != ay, by - ay, 1.0)
        x_cross = starts[:, 0] + (p[..., 1] - ay) * (ends[:, 0] - starts[:, 0]) / dy
        crossing = straddles & (x_cross > p[..., 0])
        if edge_mask is not None:
            mask = edge_mask if edge_mask.dim() == 1 else edge_mask[r0 : r0 + rows]
            crossing = crossing & mask
        inside[r0 : r0 + rows] = (crossing.sum(1) % 2) == 1
    return inside
