"""The compiled even-odd depth test of :func:`~ontrack.maps.rings.orient_rings`.

One probe per ring against the edges of every other ring: the ray-casting rule of
:func:`~ontrack.geometry.parity.even_odd_contains` with the same floating-point operations in
the same order (numba neither fuses a multiply and an add nor reorders them without
``fastmath``), so each probe gets the answer the tensor version gives it, without the
``(rings, edges)`` temporaries.

Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def odd_depth(
    probes: NDArray[np.float64],
    starts: NDArray[np.float64],
    ends: NDArray[np.float64],
    owner: NDArray[np.int64],
) -> NDArray[np.bool_]:  # pragma: no cover - numba
    """Whether probe ``i`` lies inside the even-odd fill of the edges not owned by ring ``i``.

    Args:
        probes: ``(N, 2)`` one point per ring.
        starts: ``(E, 2)`` edge starts.
        ends: ``(E, 2)`` edge ends.
        owner: ``(E,)`` the ring of each edge.

    Returns:
        ``(N,)`` True where the ray towards +x crosses an odd number of the other rings' edges
        (an edge counts when its end y values straddle the probe's, half-open, and its crossing
        x lies strictly right of the probe).
    """
    odd = np.zeros(len(probes), dtype=np.bool_)
    for i in range(len(probes)):
        px, py = probes[i, 0], probes[i, 1]
        crossings = 0
        for k in range(len(starts)):
            if owner[k] == i:
                continue
            ay, by = starts[k, 1], ends[k, 1]
            if (ay > py) == (by > py):
                continue
            dy = by - ay if by != ay else 1.0
            x_cross = starts[k, 0] + (py - ay) * (ends[k, 0] - starts[k, 0]) / dy
            if x_cross > px:
                crossings += 1
        odd[i] = crossings % 2 == 1
    return odd
