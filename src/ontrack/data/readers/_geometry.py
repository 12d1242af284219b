"""Small numpy/shapely helpers shared by the readers.

Conventions (the README's "Conventions"; :class:`~ontrack.data.scene.MapData`): metres, yaw =
``atan2(dy, dx)`` wrapped to (-pi, pi]; rings are stored *open* (no repeated closing point) and
their even-odd fill is the drivable area.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from ontrack.data.scene import FloatArray
from ontrack.geometry.frames import wrap_angle  # re-exported for the readers
from ontrack.maps.boundary import even_odd_fill
from ontrack.maps.centerlines import polyline_directions

__all__ = [
    "EdgeOrientation",
    "centerline_with_yaw",
    "drop_repeated_points",
    "even_odd_geometry",
    "join_polyline_chains",
    "midpoint_centerline",
    "open_ring",
    "orient_road_edges",
    "polygons_to_rings",
    "polyline_yaw",
    "resample_polyline",
    "ring_problem",
    "rings_from_geometry",
    "usable_rings",
    "wrap_angle",
]

#: Points closer than this (metres) are treated as repeated points.
_DUP_EPS = 1e-6


def drop_repeated_points(xy: FloatArray, eps: float = _DUP_EPS) -> FloatArray:
    """Remove consecutive points closer than ``eps`` (keeps the first of each run).

    Args:
        xy: ``(N, D)`` points (only the first two columns are compared).
        eps: distance threshold in metres.

    Returns:
        ``(M, D)`` with ``M <= N``; an empty input stays empty.
    """
    if len(xy) < 2:
        return xy
    step = np.linalg.norm(np.diff(xy[:, :2], axis=0), axis=1)
    keep = np.concatenate([[True], step > eps])
    return np.asarray(xy[keep], dtype=np.float64)


def polyline_yaw(xy: FloatArray) -> FloatArray:
    """Heading of a polyline at each of its points.

    Point ``i`` takes the direction of the segment leaving it, ``atan2(y[i+1]-y[i], x[i+1]-x[i])``;
    the last point takes the direction of the segment arriving at it. Zero-length segments must
    have been removed first (:func:`drop_repeated_points`); a single point has no direction.

    Args:
        xy: ``(N, 2)`` points, ``N >= 2``.

    Returns:
        ``(N,)`` yaw in (-pi, pi].

    Raises:
        ValueError: if ``N < 2``.
    """
    if len(xy) < 2:
        raise ValueError(f"a polyline needs at least 2 points for a heading, got {len(xy)}")
    return wrap_angle(polyline_directions(np.asarray(xy, dtype=np.float64)[:, :2]))


def centerline_with_yaw(xy: FloatArray) -> FloatArray | None:
    """Turn a centreline polyline into ``(N, 3)`` rows of (x, y, yaw).

    Only the x and y columns of the input are used (a third column, whether elevation or a stored
    heading, is ignored and the yaw recomputed from the geometry by :func:`polyline_yaw`).
    Consecutive repeated points are dropped first.

    Args:
        xy: ``(N, 2)`` or ``(N, 3)`` points.

    Returns:
        ``(M, 3)`` float64, or None when fewer than two distinct points remain.
    """
    pts = drop_repeated_points(np.asarray(xy, dtype=np.float64)[:, :2])
    if len(pts) < 2:
        return None
    return np.column_stack([pts, polyline_yaw(pts)])


def open_ring(xy: FloatArray) -> FloatArray | None:
    """Normalise a closed ring: drop repeated points and the closing point.

    Args:
        xy: ``(N, 2)`` ring, closing point optional.

    Returns:
        ``(M, 2)`` open ring, or None when it has fewer than 3 distinct vertices (no area).
    """
    pts = drop_repeated_points(np.asarray(xy, dtype=np.float64)[:, :2])
    if len(pts) >= 2 and np.linalg.norm(pts[0] - pts[-1]) <= _DUP_EPS:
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
    (:func:`~ontrack.maps.boundary.even_odd_fill`).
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
    finite[np.unique(ring_of[~np.isfinite(raw).all(1)])] = False
    # drop_repeated_points on every ring: a ring's first point is always kept
    keep = np.ones(len(raw), dtype=bool)
    if len(raw) > 1:
        keep[1:] = np.linalg.norm(np.diff(raw, axis=0), axis=1) > _DUP_EPS
    keep[np.concatenate([[0], np.cumsum(sizes)[:-1]])[sizes > 0]] = True
    counts = np.bincount(ring_of[keep], minlength=len(arrays))
    parts = np.split(raw[keep], np.cumsum(counts)[:-1])
    candidates: list[tuple[int, FloatArray]] = []
    for k, pts in enumerate(parts):
        if not finite[k]:
            problems[k] = RING_PROBLEMS[0]
            continue
        if len(pts) >= 2 and _closes(pts[0], pts[-1]):
            pts = pts[:-1]
        if len(pts) < 3:
            problems[k] = RING_PROBLEMS[1]
            continue
        candidates.append((k, pts))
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


def _closes(first: FloatArray, last: FloatArray) -> bool:
    """Whether a ring's last point repeats its first (within :data:`_DUP_EPS`), as open_ring."""
    d = first - last
    approx = math.sqrt(float(d[0] * d[0] + d[1] * d[1]))
    if abs(approx - _DUP_EPS) > 1e-12:
        return approx <= _DUP_EPS
    return bool(np.linalg.norm(d) <= _DUP_EPS)  # open_ring's own expression at the threshold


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


def even_odd_geometry(rings: Sequence[FloatArray]) -> BaseGeometry:
    """The even-odd fill of a set of rings as a shapely geometry.

    Computed as the symmetric difference of the ring polygons (a point is inside iff it is inside
    an odd number of rings), reduced pairwise as a balanced tree so that the cost stays near
    ``O(n log n)`` overlays instead of ``n`` overlays against an ever larger accumulator. A ring
    that crosses itself enters as its own even-odd fill.

    Args:
        rings: ``(N, 2)`` rings, closing point optional.

    Returns:
        A (possibly empty) shapely geometry.
    """
    polys = _ring_polygons(rings)
    if not polys:
        return shapely.Polygon()
    while len(polys) > 1:
        polys = [
            polys[i].symmetric_difference(polys[i + 1]) if i + 1 < len(polys) else polys[i]
            for i in range(0, len(polys), 2)
        ]
    return polys[0]


def resample_polyline(xy: FloatArray, num: int) -> FloatArray:
    """Resample a polyline at ``num`` points equally spaced in arc length.

    The first and last points are kept exactly; intermediate points are linear interpolations on
    the original segments (so corners may be cut by at most one resampling step).

    Args:
        xy: ``(N, D)`` points, ``N >= 1``.
        num: number of output points, ``>= 2``.

    Returns:
        ``(num, D)`` float64. A polyline of zero length gives ``num`` copies of its first point.
    """
    pts = np.asarray(xy, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if len(pts) < 2 or s[-1] <= 0.0:
        return np.repeat(pts[:1], num, axis=0)
    t = np.linspace(0.0, s[-1], num)
    cols = [np.interp(t, s, pts[:, k]) for k in range(pts.shape[1])]
    return np.column_stack(cols)


def midpoint_centerline(left: FloatArray, right: FloatArray, spacing: float = 1.0) -> FloatArray:
    """Centreline of a lane from its left and right boundaries.

    Rule: both boundaries (oriented in the driving direction, as Argoverse 2 stores them) are
    resampled to the same number ``n`` of points equally spaced in *normalised* arc length
    (fractions ``0, 1/(n-1), ..., 1`` of each boundary's own length), and the centreline is the
    pointwise average. ``n = max(2, ceil(max(len_left, len_right) / spacing) + 1)``, so the
    centreline has roughly ``spacing`` metres between points. Pairing by arc-length fraction
    rather than by index makes the result independent of how densely each boundary was digitised.

    Args:
        left: ``(N, 2+)`` left boundary.
        right: ``(M, 2+)`` right boundary.
        spacing: target point spacing in metres.

    Returns:
        ``(n, 2)`` centreline points (x, y).
    """
    lengths = [
        float(np.linalg.norm(np.diff(np.asarray(b, dtype=np.float64)[:, :2], axis=0), axis=1).sum())
        for b in (left, right)
    ]
    n = max(2, math.ceil(max(lengths) / spacing) + 1)
    lr = resample_polyline(np.asarray(left, dtype=np.float64)[:, :2], n)
    rr = resample_polyline(np.asarray(right, dtype=np.float64)[:, :2], n)
    return np.asarray(0.5 * (lr + rr), dtype=np.float64)


@dataclass(frozen=True)
class EdgeOrientation:
    """Outcome of :func:`orient_road_edges` for one polyline.

    Attributes:
        reversed: True if the polyline was reversed to put the road on its left.
        left_fraction: length-weighted fraction of its segments whose nearest centreline point
            lies on the left *after* orientation (1.0 = unanimous; near 0.5 = ambiguous, e.g. a
            median with lanes on both sides).
        decided: False when no centreline point was within reach: the source orientation is
            kept as is.
    """

    reversed: bool
    left_fraction: float
    decided: bool


def orient_road_edges(
    edges: Sequence[FloatArray],
    centerlines: Sequence[FloatArray],
    max_distance: float = 30.0,
    candidates: int = 8,
) -> tuple[tuple[FloatArray, ...], tuple[EdgeOrientation, ...]]:
    """Orient road-edge polylines so that the road is on their left.

    Rule: every segment of an edge (midpoint ``m``, direction ``d``) looks for the nearest lane
    centreline point ``c`` (connectors included) within ``max_distance`` that it can *see*: the
    straight line from ``m`` to ``c`` must not cross any road edge (a lane behind another edge
    belongs to another road). Up to ``candidates`` nearest centreline points are tried in order
    of distance. The segment votes "left" when ``cross(d, c - m) > 0`` and "right" when it is
    negative, weighted by the segment length; segments that see no lane do not vote. If the right
    votes outweigh the left votes the whole polyline is reversed (a polyline is oriented as a
    whole, never split). An edge with no vote keeps its source orientation and is reported as
    undecided.

    Args:
        edges: ``(N, 2)`` polylines.
        centerlines: ``(M, 2+)`` centrelines (only x, y used).
        max_distance: search radius in metres.
        candidates: centreline points tried per segment.

    Returns:
        The oriented edges (same order, repeated points dropped) and one
        :class:`EdgeOrientation` per edge.
    """
    clean = [drop_repeated_points(np.asarray(e, dtype=np.float64)[:, :2]) for e in edges]
    cl = [np.asarray(c, dtype=np.float64)[:, :2] for c in centerlines if len(c) > 0]
    pts = np.concatenate(cl, axis=0) if cl else np.zeros((0, 2))
    undecided = EdgeOrientation(False, float("nan"), False)
    usable = [i for i, e in enumerate(clean) if len(e) >= 2]
    if len(pts) == 0 or not usable:
        return tuple(clean), tuple(undecided for _ in clean)

    # all segments of all edges, flattened
    seg_edge = np.concatenate([np.full(len(clean[i]) - 1, i) for i in usable])
    a = np.concatenate([clean[i][:-1] for i in usable])
    b = np.concatenate([clean[i][1:] for i in usable])
    mid = 0.5 * (a + b)
    d = b - a
    w = np.linalg.norm(d, axis=1)
    edge_tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
    pt_tree = shapely.STRtree(shapely.points(pts))

    # candidate lane points per segment, nearest first (brute force within the search radius)
    pairs = pt_tree.query(shapely.points(mid), predicate="dwithin", distance=max_distance)
    s_idx, p_idx = np.asarray(pairs[0]), np.asarray(pairs[1])
    dist = np.linalg.norm(pts[p_idx] - mid[s_idx], axis=1)
    order = np.lexsort((dist, s_idx))
    s_idx, p_idx, dist = s_idx[order], p_idx[order], dist[order]
    first = np.searchsorted(s_idx, s_idx, side="left")
    rank = np.arange(len(s_idx)) - first
    sel = rank < candidates
    s_idx, p_idx, dist = s_idx[sel], p_idx[sel], dist[sel]

    vote = np.zeros(len(mid))  # +1 left, -1 right, 0 none
    done = np.zeros(len(mid), dtype=bool)
    for r in range(candidates):
        at = np.flatnonzero((rank[sel] == r) & ~done[s_idx])
        if len(at) == 0:
            break
        si, pi = s_idx[at], p_idx[at]
        direction = (pts[pi] - mid[si]) / np.maximum(dist[at], 1e-12)[:, None]
        start = mid[si] + 1e-3 * direction
        sight = shapely.linestrings(np.stack([start, pts[pi]], axis=1))
        hit = edge_tree.query(sight, predicate="intersects")
        blocked = np.zeros(len(at), dtype=bool)
        blocked[np.asarray(hit[0], dtype=np.int64)] = True
        ok = ~blocked
        rel = pts[pi[ok]] - mid[si[ok]]
        cross = d[si[ok], 0] * rel[:, 1] - d[si[ok], 1] * rel[:, 0]
        vote[si[ok]] = np.sign(cross)
        done[si[ok]] = True

    out: list[FloatArray] = []
    info: list[EdgeOrientation] = []
    left_w = np.bincount(seg_edge, weights=w * (vote > 0), minlength=len(clean))
    right_w = np.bincount(seg_edge, weights=w * (vote < 0), minlength=len(clean))
    for i, e in enumerate(clean):
        total = float(left_w[i] + right_w[i])
        if total <= 0.0:
            out.append(e)
            info.append(undecided)
            continue
        flip = bool(right_w[i] > left_w[i])
        out.append(np.ascontiguousarray(e[::-1]) if flip else e)
        info.append(EdgeOrientation(flip, float(max(left_w[i], right_w[i]) / total), True))
    return tuple(out), tuple(info)


def join_polyline_chains(
    polylines: Sequence[FloatArray], eps: float = _DUP_EPS
) -> tuple[tuple[FloatArray, ...], int]:
    """Join polylines that continue each other head to tail into single polylines.

    Sources cut one continuous road edge into several polylines (Waymo: ~30 joints per
    scenario on the sample data), each starting where the previous one ends. Kept apart, each
    piece ends with its own one-sided pseudo-normal, and past a joint whose turn exceeds 90
    degrees the sign of the signed distance would depend on which piece wins the tie; joined,
    the joint is an ordinary vertex. Rule: polyline ``a`` continues into ``b`` when ``a``'s
    last point is within ``eps`` of ``b``'s first point and the link is unambiguous (``a`` has
    no other such successor, ``b`` no other such predecessor). A chain that comes back to its
    start is closed (its last point set to its first exactly, the closing convention of
    :meth:`~ontrack.maps.boundary.RoadEdges.from_polylines`). Orientation is never changed:
    only head-to-tail joints are followed.

    Args:
        polylines: ``(N, 2)`` polylines (open or closed).
        eps: joint tolerance in metres.

    Returns:
        ``(joined, merged)``: the chains in the order of their first piece, and the number of
        source polylines that were appended to another one.
    """
    lines = [np.asarray(p, dtype=np.float64)[:, :2] for p in polylines]
    n = len(lines)

    def closed(p: FloatArray) -> bool:
        return len(p) > 3 and bool(np.all(p[0] == p[-1]))

    open_ids = [i for i in range(n) if len(lines[i]) >= 2 and not closed(lines[i])]
    if len(open_ids) < 2:
        return tuple(lines), 0
    heads = np.stack([lines[i][0] for i in open_ids])
    tails = np.stack([lines[i][-1] for i in open_ids])
    tree = shapely.STRtree(shapely.points(heads))
    pairs = tree.query(shapely.points(tails), predicate="dwithin", distance=eps)
    tail_k, head_k = np.asarray(pairs[0]), np.asarray(pairs[1])
    keep = tail_k != head_k
    tail_k, head_k = tail_k[keep], head_k[keep]
    succ_count = np.bincount(tail_k, minlength=len(open_ids))
    pred_count = np.bincount(head_k, minlength=len(open_ids))
    successor: dict[int, int] = {}
    for t, h in zip(tail_k.tolist(), head_k.tolist(), strict=True):
        if succ_count[t] == 1 and pred_count[h] == 1:
            successor[open_ids[t]] = open_ids[h]
    has_pred = set(successor.values())
    used = np.zeros(n, dtype=bool)
    merged = 0

    def chain_from(start: int) -> FloatArray:
        nonlocal merged
        parts = [lines[start]]
        used[start] = True
        cur = start
        while cur in successor and not used[successor[cur]]:
            cur = successor[cur]
            parts.append(lines[cur][1:])
            used[cur] = True
            merged += 1
        joined = np.concatenate(parts)
        if successor.get(cur) == start:  # came back to its start: a closed ring
            joined[-1] = joined[0]
        return joined

    out: list[FloatArray] = [np.zeros((0, 2))] * n  # placeholder per first piece
    firsts: list[int] = []
    for i in range(n):  # isolated polylines and chain heads (pieces without a predecessor)
        if i not in has_pred:
            out[i] = chain_from(i)
            firsts.append(i)
    for i in range(n):  # what is left are pure cycles
        if not used[i]:
            out[i] = chain_from(i)
            firsts.append(i)
    out = [out[i] for i in sorted(firsts)]
    return tuple(out), merged
