"""Geometry kernels: exact, batched, differentiable point-segment queries in bounded memory.

One public entry per operation, each taking a ``backend`` resolved in one place
(:func:`resolve_backend`, :mod:`ontrack.geometry.backends`):

- :func:`nearest_elements`: index of the segment minimising a distance-based cost (the search;
  :func:`gather_elements` reads the winners back);
- :func:`signed_distance_to_edges`: signed distance to oriented edges, and :func:`hinge_sums`,
  the offroad hinge summed over each trajectory;
- :func:`direction_costs`: the distance-plus-heading minimum per point, and
  :func:`direction_sums`, its sum over each trajectory in one compiled pass;
- :func:`with_precomputed_gradient` (:mod:`ontrack.geometry.autograd`): autograd for kernels
  that return their own gradient.
"""

from ontrack.geometry.autograd import with_precomputed_gradient, with_precomputed_gradients
from ontrack.geometry.backends import (
    Backend,
    ResolvedBackend,
    numba_workspace_bytes,
    resolve_backend,
    triton_installed,
    triton_interpreted,
)
from ontrack.geometry.cost_models import HeadingTerm, PairCost
from ontrack.geometry.culled_search import use_compiled_kernels
from ontrack.geometry.direction import DirectionCosts, direction_costs, direction_sums
from ontrack.geometry.parity import even_odd_contains
from ontrack.geometry.search import gather_elements, nearest_elements
from ontrack.geometry.segments import cross2, safe_norm, squared_distance_to_segments
from ontrack.geometry.signed_distance import EdgeDistance, hinge_sums, signed_distance_to_edges

__all__ = [
    "Backend",
    "DirectionCosts",
    "EdgeDistance",
    "HeadingTerm",
    "PairCost",
    "ResolvedBackend",
    "cross2",
    "direction_costs",
    "direction_sums",
    "even_odd_contains",
    "gather_elements",
    "hinge_sums",
    "nearest_elements",
    "numba_workspace_bytes",
    "resolve_backend",
    "safe_norm",
    "signed_distance_to_edges",
    "squared_distance_to_segments",
    "triton_installed",
    "triton_interpreted",
    "use_compiled_kernels",
    "with_precomputed_gradient",
    "with_precomputed_gradients",
]
