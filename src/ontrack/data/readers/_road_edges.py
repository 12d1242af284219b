"""Road-edge polylines at read time: joining pieces head to tail, orienting them road-left.

Convention (:class:`~ontrack.data.scene.MapData` ``road_edges``): a road edge is a polyline with
the road on its left.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from ontrack.data.readers._polylines import DUP_EPS, drop_repeated_points
from ontrack.data.scene import FloatArray, IntArray

__all__ = ["EdgeOrientation", "join_polyline_chains", "orient_road_edges"]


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
    lane_points = np.concatenate(cl, axis=0) if cl else np.zeros((0, 2))
    usable = [i for i, e in enumerate(clean) if len(e) >= 2]
    if len(lane_points) == 0 or not usable:
        return tuple(clean), tuple(_UNDECIDED for _ in clean)
    segments = _EdgeSegments.of(clean, usable)
    vote = _segment_votes(segments, lane_points, max_distance, candidates)
    return _orient_by_votes(clean, segments, vote)


#: The :class:`EdgeOrientation` of an edge that no segment voted on.
_UNDECIDED = EdgeOrientation(False, float("nan"), False)


@dataclass(frozen=True)
class _EdgeSegments:
    """The segments of all usable edges, flattened in edge order.

    Attributes:
        edge: ``(K,)`` index (into the edges) of each segment's edge.
        start: ``(K, 2)`` first point of each segment.
        end: ``(K, 2)`` last point.
    """

    edge: IntArray
    start: FloatArray
    end: FloatArray

    @classmethod
    def of(cls, edges: Sequence[FloatArray], usable: Sequence[int]) -> _EdgeSegments:
        """The segments of ``edges[i]`` for each ``i`` in ``usable`` (edges of >= 2 points)."""
        return cls(
            edge=np.concatenate([np.full(len(edges[i]) - 1, i) for i in usable]),
            start=np.concatenate([edges[i][:-1] for i in usable]),
            end=np.concatenate([edges[i][1:] for i in usable]),
        )


def _nearest_lane_points(
    mid: FloatArray, lane_points: FloatArray, max_distance: float, candidates: int
) -> tuple[IntArray, IntArray, FloatArray, IntArray]:
    """The up to ``candidates`` lane points within ``max_distance`` of each segment midpoint.

    Args:
        mid: ``(K, 2)`` segment midpoints.
        lane_points: ``(P, 2)`` centreline points.
        max_distance: search radius, metres.
        candidates: points kept per segment (the nearest).

    Returns:
        ``(segment, point, distance, rank)``, one entry per (segment, lane point) pair, sorted
        by segment and then by distance (ties in the order of the tree query); ``rank`` is the
        pair's place among its segment's pairs (0 = nearest), below ``candidates``.
    """
    pt_tree = shapely.STRtree(shapely.points(lane_points))
    pairs = pt_tree.query(shapely.points(mid), predicate="dwithin", distance=max_distance)
    s_idx, p_idx = np.asarray(pairs[0]), np.asarray(pairs[1])
    dist = np.linalg.norm(lane_points[p_idx] - mid[s_idx], axis=1)
    order = np.lexsort((dist, s_idx))
    s_idx, p_idx, dist = s_idx[order], p_idx[order], dist[order]
    first = np.searchsorted(s_idx, s_idx, side="left")
    rank = np.arange(len(s_idx)) - first
    sel = rank < candidates
    return s_idx[sel], p_idx[sel], dist[sel], rank[sel]


def _segment_votes(
    segments: _EdgeSegments, lane_points: FloatArray, max_distance: float, candidates: int
) -> FloatArray:
    """Each segment's vote: the side of the nearest lane point it can see (see the rule above).

    Candidates are tried nearest first (:func:`_nearest_lane_points`); a sight line from just
    past the midpoint (1 mm towards the point, so that it does not touch its own segment) to the
    point that meets any edge segment is blocked, and the segment tries its next candidate.

    Returns:
        ``(K,)`` float64: +1 (lane on the left), -1 (on the right), 0 (no visible lane, or a lane
        point on the segment's line).
    """
    a, b = segments.start, segments.end
    mid = 0.5 * (a + b)
    d = b - a
    edge_tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
    s_idx, p_idx, dist, rank = _nearest_lane_points(mid, lane_points, max_distance, candidates)
    vote = np.zeros(len(mid))  # +1 left, -1 right, 0 none
    done = np.zeros(len(mid), dtype=bool)
    for r in range(candidates):
        at = np.flatnonzero((rank == r) & ~done[s_idx])
        if len(at) == 0:
            break
        si, pi = s_idx[at], p_idx[at]
        direction = (lane_points[pi] - mid[si]) / np.maximum(dist[at], 1e-12)[:, None]
        start = mid[si] + 1e-3 * direction
        sight = shapely.linestrings(np.stack([start, lane_points[pi]], axis=1))
        hit = edge_tree.query(sight, predicate="intersects")
        blocked = np.zeros(len(at), dtype=bool)
        blocked[np.asarray(hit[0], dtype=np.int64)] = True
        ok = ~blocked
        rel = lane_points[pi[ok]] - mid[si[ok]]
        cross = d[si[ok], 0] * rel[:, 1] - d[si[ok], 1] * rel[:, 0]
        vote[si[ok]] = np.sign(cross)
        done[si[ok]] = True
    return vote


def _orient_by_votes(
    edges: Sequence[FloatArray], segments: _EdgeSegments, vote: FloatArray
) -> tuple[tuple[FloatArray, ...], tuple[EdgeOrientation, ...]]:
    """Reverse each edge whose length-weighted right votes outweigh its left votes.

    Returns:
        As :func:`orient_road_edges`: the edges (a reversed one as a new contiguous array) and
        their :class:`EdgeOrientation` (:data:`_UNDECIDED` for an edge without votes).
    """
    w = np.linalg.norm(segments.end - segments.start, axis=1)
    left_w = np.bincount(segments.edge, weights=w * (vote > 0), minlength=len(edges))
    right_w = np.bincount(segments.edge, weights=w * (vote < 0), minlength=len(edges))
    out: list[FloatArray] = []
    info: list[EdgeOrientation] = []
    for i, e in enumerate(edges):
        total = float(left_w[i] + right_w[i])
        if total <= 0.0:
            out.append(e)
            info.append(_UNDECIDED)
            continue
        flip = bool(right_w[i] > left_w[i])
        out.append(np.ascontiguousarray(e[::-1]) if flip else e)
        info.append(EdgeOrientation(flip, float(max(left_w[i], right_w[i]) / total), True))
    return tuple(out), tuple(info)


def join_polyline_chains(
    polylines: Sequence[FloatArray], eps: float = DUP_EPS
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
