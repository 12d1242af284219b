"""Rings and polylines as map input: checked points, repeats dropped, orientation, even-odd fill.

What the map containers (:mod:`ontrack.maps.boundary`, :mod:`ontrack.maps.centerlines`) and the
readers need of raw coordinates before edges are built: :func:`as_points` (a finite ``(N, 2)``
array or an error naming it), :func:`drop_repeats`, :func:`even_odd_fill` of a ring that may
cross itself and the simple rings of that fill (:func:`even_odd_rings`), :func:`is_simple`,
:func:`signed_area` and :func:`orient_rings` (the fill on the left of every ring).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from ontrack.geometry.parity import even_odd_contains
from ontrack.maps import _ring_kernels

__all__ = [
    "as_points",
    "drop_repeats",
    "even_odd_fill",
    "even_odd_rings",
    "is_simple",
    "orient_rings",
    "signed_area",
]

FloatArray = NDArray[np.float64]


def as_points(value: ArrayLike, name: str) -> FloatArray:
    """Convert one polyline to a finite ``(N, 2)`` float64 array or raise naming it."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: expected an (N, 2) array of coordinates") from error
    if array.ndim != 2 or array.shape[1] < 2:
        raise ValueError(f"{name}: expected shape (N, 2), got {array.shape}")
    array = array[:, :2]
    if not np.isfinite(array).all():
        raise ValueError(f"{name}: contains NaN or infinite coordinates")
    return array


def drop_repeats(points: FloatArray, closed: bool) -> FloatArray:
    """Remove consecutive duplicate points (zero-length edges), wrapping around if closed."""
    if len(points) == 0:
        return points
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(points[1:] != points[:-1], axis=1)
    points = np.compress(keep, points, axis=0)  # (points[keep], faster on (N, 2) rows)
    if closed:
        while len(points) > 1 and np.all(points[-1] == points[0]):
            points = points[:-1]
    return points


def even_odd_fill(ring: ArrayLike) -> Any:
    """The even-odd fill of one closed ring, self-intersecting or not, as shapely geometry.

    A point is inside when a ray from it crosses the ring an odd number of times: a bow-tie's
    two lobes are both inside, the centre of a pentagram (wound twice) is not. Computed by noding
    the ring's lines at their crossings, cutting the plane into faces (``shapely.polygonize``),
    and keeping the faces whose interior point has an odd crossing count.

    Args:
        ring: ``(N, 2)`` vertices, closing point optional.

    Returns:
        A (Multi)Polygon, empty when the fill is.
    """
    import shapely

    points = np.asarray(ring, dtype=np.float64)[:, :2]
    closed = np.concatenate([points, points[:1]])
    noded = shapely.unary_union(shapely.LineString(closed))
    faces = list(shapely.get_parts(shapely.polygonize(list(shapely.get_parts(noded)))))
    if not faces:
        return shapely.Polygon()
    probes = torch.as_tensor(
        np.array([f.representative_point().coords[0] for f in faces]), dtype=torch.float64
    )
    odd = even_odd_contains(
        probes,
        torch.as_tensor(closed[:-1], dtype=torch.float64),
        torch.as_tensor(closed[1:], dtype=torch.float64),
    ).numpy()
    return shapely.unary_union([f for f, inside in zip(faces, odd, strict=True) if inside])


def even_odd_rings(ring: FloatArray) -> list[FloatArray]:
    """Open simple rings (exteriors and holes) whose even-odd fill is that of ``ring``."""
    import shapely
    from shapely.geometry import Polygon

    fill = even_odd_fill(ring)
    polygons = [g for g in shapely.get_parts(fill) if isinstance(g, Polygon) and not g.is_empty]
    rings = []
    for polygon in polygons:
        for boundary in [polygon.exterior, *polygon.interiors]:
            points = drop_repeats(np.asarray(boundary.coords, dtype=np.float64)[:, :2], True)
            if len(points) >= 3:
                rings.append(points)
    return rings


def signed_area(ring: FloatArray) -> float:
    """The signed area of an open ring (positive when counter-clockwise), square metres."""
    x, y = ring[:, 0], ring[:, 1]
    # (the next vertex's coordinate of each vertex, as ``np.roll(., -1)`` gives it)
    y_next, x_next = np.concatenate((y[1:], y[:1])), np.concatenate((x[1:], x[:1]))
    return 0.5 * float(np.dot(x, y_next) - np.dot(y, x_next))


def is_simple(rings: Sequence[FloatArray]) -> list[bool]:
    """Per ring (open, >= 3 distinct points): True when it is simple (no crossing, no touch)."""
    if not rings:
        return []
    import shapely

    closed = [shapely.LinearRing(np.concatenate([r, r[:1]])) for r in rings]
    return [bool(v) for v in shapely.is_simple(np.array(closed, dtype=object))]


def orient_rings(rings: list[FloatArray]) -> list[FloatArray]:
    """Orient rings so that the even-odd fill lies on their left.

    A ring contained by an even number of the other rings bounds filled area on its inside and
    becomes counter-clockwise; one contained by an odd number is a hole and becomes clockwise.
    Containment is tested at the midpoint of each ring's longest edge. Rings must not cross each
    other (touching is fine).
    """
    if not rings:
        return []
    if len(rings) == 1:  # no other ring can contain it: it bounds filled area
        ring = rings[0]
        return [ring if signed_area(ring) > 0 else ring[::-1].copy()]
    sizes = np.array([len(r) for r in rings])
    owner = np.repeat(np.arange(len(rings)), sizes)
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    starts = np.concatenate(rings)
    following = np.arange(len(starts)) + 1
    following[first + sizes - 1] = first  # the last vertex of a ring goes back to its first
    ends = starts[following]
    edge_length = np.linalg.norm(ends - starts, axis=1)
    longest = [
        a + int(np.argmax(edge_length[a : a + n])) for a, n in zip(first, sizes, strict=True)
    ]
    probes = (starts[longest] + ends[longest]) / 2
    depth_odd = _ring_kernels.odd_depth(probes, starts, ends, owner.astype(np.int64))
    oriented = []
    for ring, is_hole in zip(rings, depth_odd, strict=True):
        counter_clockwise = signed_area(ring) > 0
        oriented.append(ring if counter_clockwise != bool(is_hole) else ring[::-1].copy())
    return oriented
