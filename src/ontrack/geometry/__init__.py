"""Geometry kernels: exact, batched, differentiable point-segment queries in bounded memory."""

from ontrack.geometry.parity import even_odd_contains
from ontrack.geometry.search import nearest_elements
from ontrack.geometry.segments import cross2, safe_norm, squared_distance_to_segments
from ontrack.geometry.signed_distance import EdgeDistance, signed_distance_to_edges

__all__ = [
    "EdgeDistance",
    "cross2",
    "even_odd_contains",
    "nearest_elements",
    "safe_norm",
    "signed_distance_to_edges",
    "squared_distance_to_segments",
]
