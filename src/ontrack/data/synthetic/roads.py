"""Road layouts of the synthetic generator: lanes, connectors, drivable area, road lines.

All in the layout's local frame (metres; yaw ``atan2(dy, dx)`` wrapped to (-pi, pi]); see the
package docs for the geometry.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry import Polygon, box

from ontrack.data.scene import FloatArray
from ontrack.data.synthetic.config import CENTER_LINE_TYPE, LANE_LINE_TYPE, SyntheticConfig
from ontrack.geometry.frames import wrap_angle

_SAMPLE_SPACING = 1.0  # metres between centreline / line samples
_BEZIER_DENSE = 400  # dense samples used to arc-length parametrise a Bezier curve
_FILLET_QUAD_SEGS = 16


def _right(d: FloatArray) -> FloatArray:
    """Unit normal pointing to the right of direction ``d``."""
    return np.array([d[1], -d[0]], dtype=np.float64)


@functools.lru_cache(maxsize=512)
def _unit_steps(n: int) -> tuple[FloatArray, FloatArray]:
    """``t = np.linspace(0, 1, n)`` as a column ``(n, 1)`` and ``1 - t`` (read-only, cached).

    Layouts sample many segments with the same number of points; the arrays are exactly what
    the two expressions give, computed once.
    """
    t = np.linspace(0.0, 1.0, n)[:, None]
    rest = 1 - t
    t.setflags(write=False)
    rest.setflags(write=False)
    return t, rest


def _sample_segment(p0: FloatArray, p1: FloatArray) -> FloatArray:
    """Sample the segment ``p0 -> p1`` about every metre as (x, y, yaw), both ends included."""
    length = float(np.hypot(*(p1 - p0)))
    n = max(2, math.ceil(length / _SAMPLE_SPACING) + 1)
    t, rest = _unit_steps(n)
    xy = p0[None, :] * rest + p1[None, :] * t
    yaw = np.full((n, 1), math.atan2(p1[1] - p0[1], p1[0] - p0[0]))
    return np.concatenate([xy, yaw], axis=1)


def _sample_bezier(ctrl: FloatArray) -> FloatArray:
    """Sample a cubic Bezier ``(4, 2)`` uniformly in arc length (about 1 m) as (x, y, yaw)."""

    def evaluate(t: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = t[:, None]
        u = 1 - t
        pts = u**3 * ctrl[0] + 3 * u**2 * t * ctrl[1] + 3 * u * t**2 * ctrl[2] + t**3 * ctrl[3]
        der = 3 * u**2 * (ctrl[1] - ctrl[0]) + 6 * u * t * (ctrl[2] - ctrl[1])
        der = der + 3 * t**2 * (ctrl[3] - ctrl[2])
        return pts, der

    dense_t = _unit_steps(_BEZIER_DENSE)[0][:, 0]
    dense, _ = evaluate(dense_t)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    n = max(2, math.ceil(cum[-1] / _SAMPLE_SPACING) + 1)
    t = np.interp(np.linspace(0.0, cum[-1], n), cum, dense_t)
    pts, der = evaluate(t)
    yaw = np.arctan2(der[:, 1], der[:, 0])
    pts[0], pts[-1] = ctrl[0], ctrl[3]
    return np.concatenate([pts, yaw[:, None]], axis=1)


def _connector(p0: FloatArray, d0: FloatArray, p3: FloatArray, d3: FloatArray) -> FloatArray:
    """Tangent-continuous curve from ``p0`` heading ``d0`` to ``p3`` heading ``d3``.

    A straight segment when the directions agree, otherwise a cubic Bezier whose handles lie on
    the two tangent lines; its handle lengths reproduce a circular arc when the tangent lengths are
    equal (the right-turn case).
    """
    cross = d0[0] * d3[1] - d0[1] * d3[0]
    if abs(cross) < 1e-9:
        return _sample_segment(p0, p3)
    # Solve p0 + a d0 = p3 - b d3 for the tangent lengths a, b.
    mat = np.stack([d0, d3], axis=1)
    a, b = np.linalg.solve(mat, p3 - p0)
    theta = math.acos(float(np.clip(np.dot(d0, d3), -1.0, 1.0)))
    ratio = 4.0 / 3.0 * math.tan(theta / 4) / math.tan(theta / 2)
    ctrl = np.stack([p0, p0 + ratio * a * d0, p3 - ratio * b * d3, p3])
    return _sample_bezier(ctrl)


def _offset(ref: FloatArray, d: float) -> FloatArray:
    """Offset a (x, y, yaw) polyline by ``d`` metres to its left (negative: right)."""
    yaw = ref[:, 2]
    xy = ref[:, :2] + d * np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
    return np.concatenate([xy, yaw[:, None]], axis=1)


def _reverse(poly: FloatArray) -> FloatArray:
    """Reverse the direction of a (x, y, yaw) polyline."""
    out = poly[::-1].copy()
    out[:, 2] = wrap_angle(out[:, 2] + np.pi)
    return out


@dataclass
class Lane:
    """A lane centreline ``(N, 3)`` (x, y, yaw), its kind and the lanes that continue it."""

    points: FloatArray
    is_connector: bool = False
    maneuver: str | None = None
    successors: list[int] = field(default_factory=list)

    @functools.cached_property
    def length(self) -> float:
        """Polyline length in metres (computed once: ``points`` never change after building)."""
        return float(np.sum(np.hypot(*np.diff(self.points[:, :2], axis=0).T)))


@dataclass
class Layout:
    """A road layout in its local frame: lanes, drivable polygon, road lines, target lanes."""

    name: str
    lanes: list[Lane]
    drivable: Any  # shapely Polygon
    road_lines: list[FloatArray]
    road_line_types: list[str]
    target_lanes: list[list[int]]  # candidate lanes of the target, grouped by approach
    lanes_per_direction: dict[str, int]
    center: FloatArray | None = None
    # Routes already built on this layout (see vehicles.layout_route), by lane ids and settings.
    routes: dict[tuple[Any, ...], Any] = field(default_factory=dict, repr=False, compare=False)


def _road_lines_for(ref: FloatArray, n: int, w: float) -> tuple[list[FloatArray], list[str]]:
    """Centre line and lane dividers of a two-way road with ``n`` lanes per direction."""
    lines: list[FloatArray] = []
    types: list[str] = []
    for j in range(-(n - 1), n):
        lines.append(_offset(ref, j * w)[:, :2].copy())
        types.append(CENTER_LINE_TYPE if j == 0 else LANE_LINE_TYPE)
    return lines, types


def _two_way_road(ref: FloatArray, n: int, w: float) -> tuple[list[Lane], Any]:
    """Lanes and strip polygon of a two-way road along the reference polyline ``ref``."""
    lanes: list[Lane] = []
    for k in range(n):
        lanes.append(Lane(_offset(ref, -(k + 0.5) * w)))
        lanes.append(Lane(_reverse(_offset(ref, (k + 0.5) * w))))
    right = _offset(ref, -n * w)[:, :2]
    left = _offset(ref, n * w)[:, :2]
    strip = Polygon(np.concatenate([right, left[::-1]]))
    return lanes, strip


def _draw_lanes(rng: np.random.Generator, cfg: SyntheticConfig) -> int:
    p = np.asarray(cfg.lanes_per_direction_weights, dtype=np.float64)
    return int(rng.choice(3, p=p / p.sum())) + 1


def build_straight(rng: np.random.Generator, cfg: SyntheticConfig) -> Layout:
    """A straight two-way road of ``road_length`` metres."""
    n = _draw_lanes(rng, cfg)
    half = cfg.road_length / 2
    ref = _sample_segment(np.array([-half, 0.0]), np.array([half, 0.0]))
    lanes, strip = _two_way_road(ref, n, cfg.lane_width)
    lines, types = _road_lines_for(ref, n, cfg.lane_width)
    return Layout(
        "straight", lanes, strip, lines, types, [list(range(len(lanes)))], {"main": n}, None
    )


def build_curved(rng: np.random.Generator, cfg: SyntheticConfig) -> Layout:
    """A constant-curvature two-way road (radius and turning angle drawn)."""
    n = _draw_lanes(rng, cfg)
    radius = float(rng.uniform(*cfg.curve_radius_range))
    sign = 1.0 if rng.random() < 0.5 else -1.0
    length = min(cfg.road_length, cfg.max_curve_angle * radius)
    # Sample so that the outermost lane boundary is spaced at most ~1 m.
    outer = (radius + n * cfg.lane_width) / radius
    num = max(2, math.ceil(length * outer / _SAMPLE_SPACING) + 1)
    s = np.linspace(0.0, length, num)
    theta = s / radius
    x = radius * np.sin(theta)
    y = sign * radius * (1 - np.cos(theta))
    ref = np.stack([x, y, wrap_angle(sign * theta)], axis=1)
    mid = ref[[0, -1], :2].mean(axis=0)
    ref[:, :2] -= mid
    lanes, strip = _two_way_road(ref, n, cfg.lane_width)
    lines, types = _road_lines_for(ref, n, cfg.lane_width)
    return Layout("curved", lanes, strip, lines, types, [list(range(len(lanes)))], {"main": n})


def _classify_turn(d_in: FloatArray, d_out: FloatArray) -> str | None:
    cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
    dot = float(np.dot(d_in, d_out))
    if cross > 0.5:
        return "left"
    if cross < -0.5:
        return "right"
    if dot > 0.5:
        return "straight"
    return None  # U-turn


def build_intersection(rng: np.random.Generator, cfg: SyntheticConfig, four_way: bool) -> Layout:
    """A T-intersection or a 4-way intersection with kerb fillets and connectors.

    The east-west road has ``n_main`` lanes per direction and the north-south one (the stem of
    a T) ``n_cross``, both drawn, and a kerb radius drawn from ``cfg.corner_radius_range``.
    The box where the roads cross is centred on the origin; each arm runs ``cfg.arm_length``
    metres out from the end of its corner.
    """
    w = cfg.lane_width
    n_main = _draw_lanes(rng, cfg)  # east-west road
    n_cross = _draw_lanes(rng, cfg)  # north-south road (the stem of the T)
    corner = float(rng.uniform(*cfg.corner_radius_range))
    hx, hy = n_cross * w, n_main * w
    arms: list[_Arm] = [
        (np.array([-1.0, 0.0]), n_main, hx + corner),
        (np.array([1.0, 0.0]), n_main, hx + corner),
        (np.array([0.0, -1.0]), n_cross, hy + corner),
    ]
    if four_way:
        arms.append((np.array([0.0, 1.0]), n_cross, hy + corner))

    lanes: list[Lane] = []
    incoming: list[list[int]] = []
    outgoing: list[list[int]] = []
    lines: list[FloatArray] = []
    types: list[str] = []
    shapes: list[Any] = [box(-hx, -hy, hx, hy)]
    for u, n, e in arms:
        inc, out, shape = _add_arm_lanes(lanes, u, n, e, hx if u[1] == 0 else hy, w, cfg.arm_length)
        incoming.append(inc)
        outgoing.append(out)
        axis = _sample_segment(u * e, u * (e + cfg.arm_length))
        arm_lines, arm_types = _road_lines_for(axis, n, w)
        lines += arm_lines
        types += arm_types
        shapes.append(shape)
    _add_connectors(lanes, arms, incoming, outgoing)
    # Lanes with at least two manoeuvres, grouped by arm (an arm is drawn first, then a lane).
    # (The stem of a T with several lanes has none: its lanes are left-only or right-only.)
    groups = [[i for i in inc if len(lanes[i].successors) >= 2] for inc in incoming]
    target_lanes = [g for g in groups if g]
    return Layout(
        "four_way" if four_way else "t_intersection",
        lanes,
        _filleted_area(shapes, hx, hy, corner),
        lines,
        types,
        target_lanes,
        {"east_west": n_main, "north_south": n_cross},
        np.zeros(2),
    )


#: An intersection arm: unit direction out of the centre, lanes per direction, and the distance
#: from the centre where its lanes start.
_Arm = tuple[FloatArray, int, float]


def _add_arm_lanes(
    lanes: list[Lane], u: FloatArray, n: int, e: float, inner: float, w: float, length: float
) -> tuple[list[int], list[int], Any]:
    """Append an arm's lanes to ``lanes``: ``n`` incoming (towards the centre), ``n`` outgoing.

    Args:
        lanes: the layout's lanes so far (appended to).
        u: ``(2,)`` unit direction of the arm, out of the centre.
        n: lanes per direction.
        e: distance from the centre where the lanes start.
        inner: distance from the centre to the crossing box's side the arm leaves from.
        w: lane width.
        length: arm length from ``e``.

    Returns:
        ``(incoming, outgoing, strip)``: the new lanes' indices, kerb lane last (lane ``k`` is
        ``k + 0.5`` widths right of the arm's axis), and the arm's road strip polygon from the
        box's side to its far end.
    """
    d_in = -u
    inc, out = [], []
    for k in range(n):
        off = _right(d_in) * (k + 0.5) * w
        lanes.append(Lane(_sample_segment(u * (e + length) + off, u * e + off)))
        inc.append(len(lanes) - 1)
    for k in range(n):
        off = _right(u) * (k + 0.5) * w
        lanes.append(Lane(_sample_segment(u * e + off, u * (e + length) + off)))
        out.append(len(lanes) - 1)
    far = u * (e + length)
    near = u * inner
    side = np.array([-u[1], u[0]]) * (n * w)
    return inc, out, Polygon([near - side, far - side, far + side, near + side])


def _add_connectors(
    lanes: list[Lane],
    arms: list[_Arm],
    incoming: list[list[int]],
    outgoing: list[list[int]],
) -> None:
    """Append the connectors of every turn between two arms (no U-turns) to ``lanes``.

    A left turn joins the innermost lanes, a right turn the kerb lanes, straight on joins lane
    ``k`` to lane ``k``; each connector becomes the successor of its incoming lane.
    """
    for i, (u_i, n_i, _) in enumerate(arms):
        for j, (u_j, n_j, _) in enumerate(arms):
            if i == j:
                continue
            name = _classify_turn(-u_i, u_j)
            if name is None:
                continue
            if name == "left":
                pairs = [(0, 0)]
            elif name == "right":
                pairs = [(n_i - 1, n_j - 1)]
            else:
                pairs = [(k, k) for k in range(min(n_i, n_j))]
            for k_in, k_out in pairs:
                a, b = incoming[i][k_in], outgoing[j][k_out]
                pts = _connector(lanes[a].points[-1, :2], -u_i, lanes[b].points[0, :2], u_j)
                lanes.append(Lane(pts, is_connector=True, maneuver=name, successors=[b]))
                lanes[a].successors.append(len(lanes) - 1)


def _filleted_area(shapes: list[Any], hx: float, hy: float, corner: float) -> Any:
    """The union of the crossing box and the arm strips, its corners rounded with ``corner``.

    The rounding (a closing: buffer out, then in) only adds area within ``corner`` of the box.
    """
    cross_shape = shapely.unary_union(shapes)
    closed = cross_shape.buffer(corner, quad_segs=_FILLET_QUAD_SEGS).buffer(
        -corner, quad_segs=_FILLET_QUAD_SEGS
    )
    clip = shapely.unary_union(
        [cross_shape, box(-hx - corner, -hy - corner, hx + corner, hy + corner)]
    )
    return shapely.unary_union([closed.intersection(clip), cross_shape])
