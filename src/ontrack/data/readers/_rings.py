"""Rings for the drivable area: validation, opening, and the rings of geometries and unions.

Conventions (:class:`~ontrack.data.scene.MapData`): rings are stored *open* (no repeated closing
point) and their even-odd fill is the drivable area; a ring that crosses or touches itself is
filled even-odd (:func:`~ontrack.maps.rings.even_odd_fill`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from ontrack.data.readers._polylines import DUP_EPS, drop_repeated_points, step_lengths
from ontrack.data.scene import BoolArray, FloatArray, IntArray
from ontrack.maps.rings import even_odd_fill

__all__ = [
    "RING_PROBLEMS",
    "open_ring",
    "polygons_to_rings",
    "ring_problem",
    "rings_from_geometry",
    "usable_rings",
]


def open_ring(xy: FloatArray) -> FloatArray | None:
    """Normalise a closed ring: drop repeated points and the closing point.

    Args:
        xy: ``(N, 2)`` ring, closing point optional.

    Returns:
        ``(M, 2)`` open ring, or None when it has fewer than 3 distinct vertices (no area).
    """
    pts = drop_repeated_points(np.asarray(xy, dtype=np.float64)[:, :2])
    if len(pts) >= 2 and np.linalg.norm(pts[0] - pts[-1]) <= DUP_EPS:
        pts = pts[:-1]
    if len(pts) < 3:
        return None
    return pts


#: Why a reader cannot use a ring (the reasons of :func:`ring_problem`).
RING_PROBLEMS = ("non-finite vertex", "fewer than 3 distinct vertices", "zero area")


def _ring_polygon(ring: FloatArray) -> BaseGeometry:
    """The area a ring bounds: its polygon, or, crossing or touching itself, its even-odd fill."""
    poly = shapely.Polygon(ring)
    return poly if poly.is_valid else even_odd_fill(ring)


def ring_problem(xy: FloatArray) -> str | None:
    """Why a ring cannot bound an area (one of :data:`RING_PROBLEMS`), or None when it can.

    A self-intersecting ring is usable: it is filled even-odd
    (:func:`~ontrack.maps.rings.even_odd_fill`).
    """
    pts = np.asarray(xy, dtype=np.float64)[:, :2]
    if not np.isfinite(pts).all():
        return RING_PROBLEMS[0]
    ring = open_ring(pts)
    if ring is None:
        return RING_PROBLEMS[1]
    if _ring_polygon(ring).area <= 1e-12:
        return RING_PROBLEMS[2]
    return None


def usable_rings(rings: Sequence[FloatArray], what: str) -> tuple[list[FloatArray], Counter[str]]:
    """The rings a reader can use, as open rings, and the others counted by reason.

    Args:
        rings: ``(N, 2+)`` rings, closing point optional.
        what: the kind of ring, for the count (``"boundary"``, ``"drivable area"``, ...).

    Returns:
        ``(kept, dropped)``: the usable rings in order (open, repeated points dropped) and
        ``"dropped <what> ring: <reason>" -> count`` for the others, which readers add to the
        scene's ``attributes["repairs"]`` (and so to the source's counts).

    The same rings and reasons as :func:`ring_problem` and :func:`open_ring` ring by ring,
    computed for all rings together (a map carries hundreds).
    """
    problems, opened = _ring_problems(rings)
    kept: list[FloatArray] = []
    dropped: Counter[str] = Counter()
    for problem, ring in zip(problems, opened, strict=True):
        if problem is not None:
            dropped[f"dropped {what} ring: {problem}"] += 1
        else:
            assert ring is not None
            kept.append(ring)
    return kept, dropped


def _ring_problems(
    rings: Sequence[FloatArray],
) -> tuple[list[str | None], list[FloatArray | None]]:
    """:func:`ring_problem` and :func:`open_ring` of every ring, with shared array operations."""
    arrays = [np.asarray(xy, dtype=np.float64)[:, :2] for xy in rings]
    problems: list[str | None] = [None] * len(arrays)
    opened: list[FloatArray | None] = [None] * len(arrays)
    if not arrays:
        return problems, opened
    sizes = np.array([len(a) for a in arrays], dtype=np.int64)
    raw = np.concatenate(arrays) if sizes.sum() else np.zeros((0, 2))
    ring_of = np.repeat(np.arange(len(arrays)), sizes)
    finite = np.ones(len(arrays), dtype=bool)
    finite[np.unique(ring_of[~(np.isfinite(raw[:, 0]) & np.isfinite(raw[:, 1]))])] = False
    # drop_repeated_points on every ring: a ring's first point is always kept
    keep = np.ones(len(raw), dtype=bool)
    if len(raw) > 1:
        keep[1:] = step_lengths(raw) > DUP_EPS
    keep[np.concatenate([[0], np.cumsum(sizes)[:-1]])[sizes > 0]] = True
    counts = np.bincount(ring_of[keep], minlength=len(arrays))
    kept = np.compress(keep, raw, axis=0)  # (raw[keep], far faster on (N, 2) rows)
    ends = np.cumsum(counts)
    begins = ends - counts
    closes = _closing(kept, begins, ends)
    candidates: list[tuple[int, FloatArray]] = []
    for k, (a, b, ok, shut) in enumerate(
        zip(begins.tolist(), ends.tolist(), finite.tolist(), closes.tolist(), strict=True)
    ):
        if not ok:
            problems[k] = RING_PROBLEMS[0]
            continue
        if shut:
            b -= 1
        if b - a < 3:
            problems[k] = RING_PROBLEMS[1]
            continue
        candidates.append((k, kept[a:b]))
    if candidates:
        polygons = shapely.polygons(
            shapely.linearrings(
                np.concatenate([pts for _, pts in candidates]),
                indices=np.repeat(np.arange(len(candidates)), [len(p) for _, p in candidates]),
            )
        )
        area = shapely.area(polygons)
        for j in np.flatnonzero(~shapely.is_valid(polygons)).tolist():
            area[j] = even_odd_fill(candidates[j][1]).area  # _ring_polygon's fallback
        for (k, pts), a in zip(candidates, area.tolist(), strict=True):
            if a <= 1e-12:
                problems[k] = RING_PROBLEMS[2]
            else:
                opened[k] = pts
    return problems, opened


def _closing(points: FloatArray, begins: IntArray, ends: IntArray) -> BoolArray:
    """Per ring ``points[begins[k]:ends[k]]``: two or more points, the last repeating the first.

    :func:`_closes` of every ring at once: the same distance, computed element-wise, and
    :func:`_closes` itself for a ring whose distance lies at the threshold.
    """
    closes = np.zeros(len(begins), dtype=bool)
    multi = np.flatnonzero(ends - begins >= 2)
    if len(multi) == 0:
        return closes
    d = points[begins[multi]] - points[ends[multi] - 1]
    approx = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    closes[multi] = approx <= DUP_EPS
    for j in np.flatnonzero(np.abs(approx - DUP_EPS) <= 1e-12).tolist():
        k = int(multi[j])
        closes[k] = _closes(points[begins[k]], points[ends[k] - 1])
    return closes


def _closes(first: FloatArray, last: FloatArray) -> bool:
    """Whether a ring's last point repeats its first (within :data:`DUP_EPS`), as open_ring."""
    d = first - last
    approx = math.sqrt(float(d[0] * d[0] + d[1] * d[1]))
    if abs(approx - DUP_EPS) > 1e-12:
        return approx <= DUP_EPS
    return bool(np.linalg.norm(d) <= DUP_EPS)  # open_ring's own expression at the threshold


def rings_from_geometry(geom: BaseGeometry) -> tuple[FloatArray, ...]:
    """All rings (exteriors and interiors) of the polygons in a geometry, as open rings.

    For a valid (Multi)Polygon the even-odd fill of the returned rings is the geometry itself.
    Non-areal parts (lines, points left over by an intersection) are ignored.

    Exteriors come out counter-clockwise and interiors clockwise (shapely's ``orient``), so that
    walking along any ring the area is on the left.

    Args:
        geom: any shapely geometry.

    Returns:
        Tuple of ``(N, 2)`` float64 rings.
    """
    rings: list[FloatArray] = []
    for poly in _iter_polygons(geom):
        poly = shapely.geometry.polygon.orient(poly, sign=1.0)
        for ring in [poly.exterior, *poly.interiors]:
            r = open_ring(np.asarray(ring.coords, dtype=np.float64))
            if r is not None:
                rings.append(r)
    return tuple(rings)


def _iter_polygons(geom: BaseGeometry) -> Iterable[shapely.Polygon]:
    if geom.is_empty:
        return
    if isinstance(geom, shapely.Polygon):
        yield geom
    elif isinstance(geom, shapely.MultiPolygon | shapely.GeometryCollection):
        for g in geom.geoms:
            yield from _iter_polygons(g)


def _ring_polygons(rings: Sequence[FloatArray]) -> list[BaseGeometry]:
    """One shapely polygon per ring with an area (closing point optional), in order.

    Rings with fewer than 3 distinct vertices are left out (readers count them first, see
    :func:`usable_rings`); a ring that crosses or touches itself becomes its even-odd fill
    (``buffer(0)`` would keep only one lobe of a bow-tie).
    """
    polys: list[BaseGeometry] = []
    for ring in rings:
        r = open_ring(ring)
        if r is None:
            continue
        polys.append(_ring_polygon(r))
    return polys


def polygons_to_rings(polygons: Sequence[FloatArray]) -> tuple[FloatArray, ...]:
    """Union possibly overlapping simple polygons and return the rings of the union.

    This is the conversion the design asks for where a source gives several overlapping
    drivable polygons (Argoverse 2): parity over the raw rings would mark overlaps as off-road,
    parity over the rings of the union does not. A self-intersecting polygon enters the union
    as its even-odd fill.

    Args:
        polygons: ``(N, 2)`` exterior rings, closing point optional.

    Returns:
        Rings of the union, see :func:`rings_from_geometry`.
    """
    polys = _ring_polygons(polygons)
    if not polys:
        return ()
    return rings_from_geometry(shapely.unary_union(polys))
