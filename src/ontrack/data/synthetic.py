"""Synthetic driving scenes with exact maps and multimodal ground truth.

The generator builds small road layouts (a straight road, a constant-curvature road, a
T-intersection and a 4-way intersection), each a two-way road with 1-3 lanes per direction and
right-hand traffic, and drives vehicles along lane routes with plausible kinematics. Every scene is
a plain :class:`~ontrack.data.scene.Scene` and is fully determined by its integer seed.

Geometry (all in world metres, yaw ``atan2(dy, dx)`` wrapped to (-pi, pi]):

- Lanes are centreline polylines ``(N, 3)`` of (x, y, yaw) sampled about every metre. In
  right-hand traffic a vehicle drives on the right of the road's reference line, so the lane on
  its left is either a same-direction lane or, for the innermost lane, the opposite direction.
- Intersection connectors are cubic Bezier curves between an incoming and an outgoing lane,
  tangent-continuous with both (``centerline_is_connector=True``). Left turns leave from the
  innermost lane into the innermost lane, right turns from the outermost lane into the outermost
  lane (a circular arc concentric with the kerb fillet), straight connectors join lanes of the same
  index. U-turns are not generated.
- The drivable area is the union of the road strips and the intersection box with rounded kerb
  fillets, returned as rings whose even-odd fill is the area. Road edges are the boundaries of that
  polygon oriented with the road on the left (exterior counter-clockwise, holes clockwise); they are
  closed rings, so the straight cuts where the map ends are road edges too. Road lines are the
  lane boundaries inside each road (the centre line and the dashed lines between lanes).

Vehicles follow a route of lanes. The longitudinal motion is a small speed controller: a desired
speed, bounded acceleration and braking, and a speed cap derived from the route curvature (lateral
acceleration ``v^2 * kappa``) propagated backwards with the planning deceleration, so vehicles
slow down before turns. A smooth lateral offset (a sum of slow sinusoids, bounded by
``lateral_noise``) keeps them inside their lane. Headings are the route tangent. Vehicles are
placed by rejection so that no two vehicle footprints overlap at any step where both are valid. A
vehicle is valid while it is on its route at least ``edge_margin`` from the map's ends: every
vehicle is present from step 0 and the current step on, and others may leave the map later.

The target (track 0) is valid at every step. At intersections it starts on an incoming lane that
allows at least two manoeuvres, picks one uniformly, and enters the intersection between
``future_steps // 12`` and ``future_steps // 2`` steps after the current one (0.5-3 s by default),
so its future is multimodal and the manoeuvres' endpoints are far apart.

Scene attributes (``Scene.attributes``):

- ``"layout"``: one of :data:`LAYOUTS`.
- ``"maneuvers"``: ``{target_track_index: [ {"name", "path", "endpoint", "route"}, ...]}`` with one
  entry per manoeuvre the target's lane allows (``"left"``, ``"straight"``, ``"right"`` at
  intersections, ``"keep"`` on plain roads). ``"path"`` is the ``(N, 2)`` route centreline from the
  target's current (noise-free) position to the end of the route, ``"endpoint"`` the ``(2,)``
  position it would reach at the last step when driving that route with the same driver model
  (same state at the current step, desired speed and lateral offset), ``"route"`` the list of
  centreline indices.
- ``"chosen_maneuver"``: the name of the manoeuvre the target actually drives.
- ``"routes"``: per track, the list of centreline indices it follows.
- ``"intersection_center"``: ``(2,)`` world position of the intersection centre, or None.
- ``"lanes_per_direction"``: per road name, the number of lanes in each direction.
- ``"seed"``: the seed the scene was generated from.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
import shapely.affinity
from numpy.typing import NDArray
from shapely.geometry import Polygon, box
from shapely.geometry.polygon import orient

from ontrack.data.scene import MapData, Scene, Tracks
from ontrack.geometry.frames import wrap_angle

FloatArray = NDArray[np.float64]

#: Layout names, in the order used by :attr:`SyntheticConfig.layout_weights`.
LAYOUTS = ("straight", "curved", "t_intersection", "four_way")

#: Manoeuvre names recorded in ``scene.attributes["maneuvers"]``.
MANEUVERS = ("left", "straight", "right", "keep")

#: Road line types used by the generator.
CENTER_LINE_TYPE = "SOLID_DOUBLE_YELLOW"
LANE_LINE_TYPE = "BROKEN_WHITE"

_SAMPLE_SPACING = 1.0  # metres between centreline / line samples
_BEZIER_DENSE = 400  # dense samples used to arc-length parametrise a Bezier curve
_FILLET_QUAD_SEGS = 16


def _default_layout_weights() -> dict[str, float]:
    return dict.fromkeys(LAYOUTS, 1.0)


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the synthetic scene generator.

    Attributes:
        seed: default seed of :func:`generate_scene` / :func:`generate_scenes` when none is given.
        layout_weights: relative probability of each layout in :data:`LAYOUTS`; missing layouts
            have weight 0.
        lanes_per_direction_weights: relative probabilities of 1, 2 and 3 lanes per direction,
            drawn independently per road.
        num_vehicles: inclusive range of the number of vehicles (target included). Fewer are
            returned when no collision-free placement is found in ``placement_attempts`` tries.
        history_steps: steps up to and including the current one.
        future_steps: steps after the current one.
        dt: time step in seconds (0.1 for 10 Hz).
        lane_width: lane width in metres.
        speed_range: range of desired and initial speeds in m/s.
        max_accel: bound on the longitudinal acceleration in m/s^2.
        max_decel: bound on the longitudinal deceleration in m/s^2 (positive number).
        planning_decel_fraction: fraction of ``max_decel`` used when slowing down ahead of turns,
            leaving headroom to the bound.
        max_lateral_accel: cap on ``v^2 * kappa`` of the route in m/s^2.
        speed_time_constant: time constant in seconds of the speed-up towards the desired speed.
        lateral_noise: bound in metres of the smooth lateral offset from the lane centreline.
        lateral_noise_period_range: range of the periods (seconds) of the offset's sinusoids.
        road_length: length of the straight road and the maximum length of the curved road.
        curve_radius_range: range of the curved road's reference radius in metres.
        max_curve_angle: maximum turning angle of the curved road in radians.
        arm_length: length of each intersection arm beyond the intersection's connector zone.
        corner_radius_range: range of the kerb fillet radius at intersection corners in metres.
        vehicle_length_range: range of vehicle lengths in metres.
        vehicle_width_range: range of vehicle widths in metres.
        edge_margin: a vehicle is valid only while it is at least this far (along its route) from
            the ends of the map.
        min_clearance: extra clearance in metres between vehicle footprints (disc approximation).
        world_offset: the layout is translated by a uniform offset in ``[-world_offset,
            world_offset]^2``.
        random_rotation: rotate each layout by a uniform random angle.
        placement_attempts: tries per vehicle in rejection sampling.
    """

    seed: int = 0
    layout_weights: Mapping[str, float] = field(default_factory=_default_layout_weights)
    lanes_per_direction_weights: tuple[float, float, float] = (0.5, 0.3, 0.2)
    num_vehicles: tuple[int, int] = (4, 10)
    history_steps: int = 21
    future_steps: int = 60
    dt: float = 0.1
    lane_width: float = 3.5
    speed_range: tuple[float, float] = (3.0, 15.0)
    max_accel: float = 2.0
    max_decel: float = 2.5
    planning_decel_fraction: float = 0.8
    max_lateral_accel: float = 2.5
    speed_time_constant: float = 1.5
    lateral_noise: float = 0.25
    lateral_noise_period_range: tuple[float, float] = (5.0, 12.0)
    road_length: float = 220.0
    curve_radius_range: tuple[float, float] = (50.0, 250.0)
    max_curve_angle: float = 0.9 * math.pi
    arm_length: float = 100.0
    corner_radius_range: tuple[float, float] = (6.0, 12.0)
    vehicle_length_range: tuple[float, float] = (4.2, 4.9)
    vehicle_width_range: tuple[float, float] = (1.8, 2.0)
    edge_margin: float = 2.5
    min_clearance: float = 0.5
    world_offset: float = 500.0
    random_rotation: bool = True
    placement_attempts: int = 30

    def __post_init__(self) -> None:
        """Validate the parameters.

        Raises:
            ValueError: if a parameter is out of range.
        """
        unknown = set(self.layout_weights) - set(LAYOUTS)
        if unknown:
            raise ValueError(f"unknown layouts {sorted(unknown)}; expected a subset of {LAYOUTS}")
        if any(w < 0 for w in self.layout_weights.values()) or not any(
            w > 0 for w in self.layout_weights.values()
        ):
            raise ValueError("layout_weights must be non-negative with a positive sum")
        if len(self.lanes_per_direction_weights) != 3 or any(
            w < 0 for w in self.lanes_per_direction_weights
        ):
            raise ValueError("lanes_per_direction_weights must be 3 non-negative weights")
        if sum(self.lanes_per_direction_weights) <= 0:
            raise ValueError("lanes_per_direction_weights must have a positive sum")
        lo, hi = self.num_vehicles
        if lo < 1 or hi < lo:
            raise ValueError(f"num_vehicles must satisfy 1 <= lo <= hi, got {self.num_vehicles}")
        if self.history_steps < 1 or self.future_steps < 1:
            raise ValueError("history_steps and future_steps must be >= 1")
        if self.dt <= 0:
            raise ValueError("dt must be positive")
        if self.lane_width <= 0:
            raise ValueError("lane_width must be positive")
        vmin, vmax = self.speed_range
        if not 0 < vmin <= vmax:
            raise ValueError(f"speed_range must satisfy 0 < min <= max, got {self.speed_range}")
        for name in ("max_accel", "max_decel", "max_lateral_accel", "speed_time_constant"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive")
        if not 0 < self.planning_decel_fraction <= 1:
            raise ValueError("planning_decel_fraction must be in (0, 1]")
        if not 0 <= self.lateral_noise < self.lane_width / 2:
            raise ValueError("lateral_noise must be in [0, lane_width / 2)")
        for name in (
            "lateral_noise_period_range",
            "curve_radius_range",
            "corner_radius_range",
            "vehicle_length_range",
            "vehicle_width_range",
        ):
            a, b = getattr(self, name)
            if not 0 < a <= b:
                raise ValueError(f"{name} must satisfy 0 < min <= max, got {(a, b)}")
        if self.curve_radius_range[0] <= 3 * self.lane_width:
            raise ValueError("curve_radius_range must exceed the width of a 3-lane half road")
        if not 0 < self.max_curve_angle < 2 * math.pi:
            raise ValueError("max_curve_angle must be in (0, 2 pi)")
        if self.road_length <= 0 or self.arm_length <= 0:
            raise ValueError("road_length and arm_length must be positive")
        if self.edge_margin < 0 or self.min_clearance < 0 or self.world_offset < 0:
            raise ValueError("edge_margin, min_clearance and world_offset must be >= 0")
        if self.placement_attempts < 1:
            raise ValueError("placement_attempts must be >= 1")

    @property
    def num_steps(self) -> int:
        """Total number of time steps (history plus future)."""
        return self.history_steps + self.future_steps

    @property
    def current_index(self) -> int:
        """Index of the current ("present") step."""
        return self.history_steps - 1


# ----------------------------------------------------------------------------------------------
# Geometry helpers (local layout frame)
# ----------------------------------------------------------------------------------------------


def _right(d: FloatArray) -> FloatArray:
    """Unit normal pointing to the right of direction ``d``."""
    return np.array([d[1], -d[0]], dtype=np.float64)


def _sample_segment(p0: FloatArray, p1: FloatArray) -> FloatArray:
    """Sample the segment ``p0 -> p1`` about every metre as (x, y, yaw), both ends included."""
    length = float(np.hypot(*(p1 - p0)))
    n = max(2, math.ceil(length / _SAMPLE_SPACING) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    xy = p0[None, :] * (1 - t) + p1[None, :] * t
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

    dense_t = np.linspace(0.0, 1.0, _BEZIER_DENSE)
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
class _Lane:
    points: FloatArray
    is_connector: bool = False
    maneuver: str | None = None
    successors: list[int] = field(default_factory=list)


@dataclass
class _Layout:
    name: str
    lanes: list[_Lane]
    drivable: Any  # shapely Polygon
    road_lines: list[FloatArray]
    road_line_types: list[str]
    target_lanes: list[list[int]]  # candidate lanes of the target, grouped by approach
    lanes_per_direction: dict[str, int]
    center: FloatArray | None = None


def _road_lines_for(ref: FloatArray, n: int, w: float) -> tuple[list[FloatArray], list[str]]:
    """Centre line and lane dividers of a two-way road with ``n`` lanes per direction."""
    lines: list[FloatArray] = []
    types: list[str] = []
    for j in range(-(n - 1), n):
        lines.append(_offset(ref, j * w)[:, :2].copy())
        types.append(CENTER_LINE_TYPE if j == 0 else LANE_LINE_TYPE)
    return lines, types


def _two_way_road(ref: FloatArray, n: int, w: float) -> tuple[list[_Lane], Any]:
    """Lanes and strip polygon of a two-way road along the reference polyline ``ref``."""
    lanes: list[_Lane] = []
    for k in range(n):
        lanes.append(_Lane(_offset(ref, -(k + 0.5) * w)))
        lanes.append(_Lane(_reverse(_offset(ref, (k + 0.5) * w))))
    right = _offset(ref, -n * w)[:, :2]
    left = _offset(ref, n * w)[:, :2]
    strip = Polygon(np.concatenate([right, left[::-1]]))
    return lanes, strip


def _draw_lanes(rng: np.random.Generator, cfg: SyntheticConfig) -> int:
    p = np.asarray(cfg.lanes_per_direction_weights, dtype=np.float64)
    return int(rng.choice(3, p=p / p.sum())) + 1


def _build_straight(rng: np.random.Generator, cfg: SyntheticConfig) -> _Layout:
    n = _draw_lanes(rng, cfg)
    half = cfg.road_length / 2
    ref = _sample_segment(np.array([-half, 0.0]), np.array([half, 0.0]))
    lanes, strip = _two_way_road(ref, n, cfg.lane_width)
    lines, types = _road_lines_for(ref, n, cfg.lane_width)
    return _Layout(
        "straight", lanes, strip, lines, types, [list(range(len(lanes)))], {"main": n}, None
    )


def _build_curved(rng: np.random.Generator, cfg: SyntheticConfig) -> _Layout:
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
    return _Layout("curved", lanes, strip, lines, types, [list(range(len(lanes)))], {"main": n})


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


def _build_intersection(rng: np.random.Generator, cfg: SyntheticConfig, four_way: bool) -> _Layout:
    w = cfg.lane_width
    n_main = _draw_lanes(rng, cfg)  # east-west road
    n_cross = _draw_lanes(rng, cfg)  # north-south road (the stem of the T)
    corner = float(rng.uniform(*cfg.corner_radius_range))
    hx, hy = n_cross * w, n_main * w
    length = cfg.arm_length
    arms: list[tuple[FloatArray, int, float]] = [
        (np.array([-1.0, 0.0]), n_main, hx + corner),
        (np.array([1.0, 0.0]), n_main, hx + corner),
        (np.array([0.0, -1.0]), n_cross, hy + corner),
    ]
    if four_way:
        arms.append((np.array([0.0, 1.0]), n_cross, hy + corner))

    lanes: list[_Lane] = []
    incoming: list[list[int]] = []
    outgoing: list[list[int]] = []
    lines: list[FloatArray] = []
    types: list[str] = []
    shapes: list[Any] = [box(-hx, -hy, hx, hy)]
    for u, n, e in arms:
        d_in = -u
        inc, out = [], []
        for k in range(n):
            off = _right(d_in) * (k + 0.5) * w
            lanes.append(_Lane(_sample_segment(u * (e + length) + off, u * e + off)))
            inc.append(len(lanes) - 1)
        for k in range(n):
            off = _right(u) * (k + 0.5) * w
            lanes.append(_Lane(_sample_segment(u * e + off, u * (e + length) + off)))
            out.append(len(lanes) - 1)
        incoming.append(inc)
        outgoing.append(out)
        ref = _sample_segment(u * e, u * (e + length))
        arm_lines, arm_types = _road_lines_for(ref, n, w)
        lines += arm_lines
        types += arm_types
        inner = hx if u[1] == 0 else hy
        half = n * w
        far = u * (e + length)
        near = u * inner
        side = np.array([-u[1], u[0]]) * half
        shapes.append(Polygon([near - side, far - side, far + side, near + side]))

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
                lanes.append(_Lane(pts, is_connector=True, maneuver=name, successors=[b]))
                lanes[a].successors.append(len(lanes) - 1)

    cross_shape = shapely.unary_union(shapes)
    closed = cross_shape.buffer(corner, quad_segs=_FILLET_QUAD_SEGS).buffer(
        -corner, quad_segs=_FILLET_QUAD_SEGS
    )
    clip = shapely.unary_union(
        [cross_shape, box(-hx - corner, -hy - corner, hx + corner, hy + corner)]
    )
    drivable = shapely.unary_union([closed.intersection(clip), cross_shape])
    # Lanes with at least two manoeuvres, grouped by arm (an arm is drawn first, then a lane).
    # (The stem of a T with several lanes has none: its lanes are left-only or right-only.)
    groups = [[i for i in inc if len(lanes[i].successors) >= 2] for inc in incoming]
    target_lanes = [g for g in groups if g]
    return _Layout(
        "four_way" if four_way else "t_intersection",
        lanes,
        drivable,
        lines,
        types,
        target_lanes,
        {"east_west": n_main, "north_south": n_cross},
        np.zeros(2),
    )


# ----------------------------------------------------------------------------------------------
# Routes and kinematics
# ----------------------------------------------------------------------------------------------


@dataclass
class _Route:
    lanes: list[int]
    xy: FloatArray  # (N, 2)
    yaw: FloatArray  # (N,) unwrapped
    s: FloatArray  # (N,)
    kappa: FloatArray  # (N,)
    lane_start: FloatArray  # arc length at which each lane of the route starts
    v_allow: FloatArray  # (N,) speed cap including braking ahead of curves

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose(self, s: FloatArray, offset: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Positions ``(T, 2)`` and unwrapped yaw ``(T,)`` at arc lengths ``s`` (clamped).

        Between samples the route is the cubic Hermite curve through the sample positions with
        the sample headings as tangents, so positions and headings are smooth (a polyline would
        concentrate the turning at its vertices and make finite-difference accelerations spiky).
        """
        s = np.clip(s, self.s[0], self.s[-1])
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        h = self.s[i + 1] - self.s[i]
        u = ((s - self.s[i]) / h)[:, None]
        t0 = np.stack([np.cos(self.yaw[i]), np.sin(self.yaw[i])], axis=1) * h[:, None]
        t1 = np.stack([np.cos(self.yaw[i + 1]), np.sin(self.yaw[i + 1])], axis=1) * h[:, None]
        p0, p1 = self.xy[i], self.xy[i + 1]
        u2, u3 = u**2, u**3
        pos = (
            (2 * u3 - 3 * u2 + 1) * p0
            + (u3 - 2 * u2 + u) * t0
            + (-2 * u3 + 3 * u2) * p1
            + (u3 - u2) * t1
        )
        der = (6 * u2 - 6 * u) * p0 + (3 * u2 - 4 * u + 1) * t0
        der = der + (-6 * u2 + 6 * u) * p1 + (3 * u2 - 2 * u) * t1
        raw = np.arctan2(der[:, 1], der[:, 0])
        yaw = self.yaw[i] + wrap_angle(raw - self.yaw[i])
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
        return np.asarray(pos + offset[:, None] * normal, dtype=np.float64), yaw


def _make_route(lanes: Sequence[_Lane], ids: Sequence[int], cfg: SyntheticConfig) -> _Route:
    parts = [lanes[ids[0]].points]
    parts += [lanes[i].points[1:] for i in ids[1:]]
    pts = np.concatenate(parts)
    xy = pts[:, :2]
    yaw = np.unwrap(pts[:, 2])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    kappa = np.gradient(yaw, s) if len(s) > 1 else np.zeros(1)
    lane_lengths = [
        float(np.sum(np.hypot(*np.diff(lanes[i].points[:, :2], axis=0).T))) for i in ids
    ]
    lane_start = np.concatenate([[0.0], np.cumsum(lane_lengths)[:-1]])
    v_lim = np.minimum(
        cfg.speed_range[1], np.sqrt(cfg.max_lateral_accel / np.maximum(np.abs(kappa), 1e-9))
    )
    b = cfg.planning_decel_fraction * cfg.max_decel
    v_allow = v_lim.copy()
    ds = np.diff(s)
    for i in range(len(s) - 2, -1, -1):
        v_allow[i] = min(v_allow[i], math.sqrt(v_allow[i + 1] ** 2 + 2 * b * ds[i]))
    return _Route(list(ids), xy, yaw, s, kappa, lane_start, v_allow)


def _simulate(
    route: _Route,
    s0: float,
    v0: float,
    v_des: float,
    offset: FloatArray,
    cfg: SyntheticConfig,
) -> tuple[FloatArray, FloatArray]:
    """Arc length and speed ``(T,)`` of the speed controller starting at ``(s0, v0)``.

    ``offset`` ``(T,)`` is the lateral offset at each step. The route parameter advances at
    ``v / (1 - kappa * offset)`` so that the offset point itself moves at the controlled speed
    ``v`` (on an offset curve the speed differs from the reference's by that factor).

    The controller is Markov in ``(s, v)``: simulating from any intermediate state with the rest of
    the offsets reproduces the rest of the trajectory exactly.
    """
    dt = cfg.dt
    n_steps = len(offset)
    s = np.empty(n_steps)
    v = np.empty(n_steps)
    s[0], v[0] = s0, v0
    rs, va, rk = route.s, route.v_allow, route.kappa
    for t in range(1, n_steps):
        sp, vp = s[t - 1], v[t - 1]
        cap = float(np.interp(sp + vp * dt, rs, va))
        target = min(v_des, cap)
        if target >= vp:
            acc = min((target - vp) / cfg.speed_time_constant, cfg.max_accel)
        else:
            acc = max((target - vp) / dt, -cfg.max_decel)
        vn = max(vp + acc * dt, 0.0)
        mid_kappa = float(np.interp(sp + 0.5 * vp * dt, rs, rk))
        factor = 1.0 - mid_kappa * 0.5 * (offset[t - 1] + offset[t])
        s[t] = sp + 0.5 * (vp + vn) * dt / factor
        v[t] = vn
    return s, v


@dataclass
class _Vehicle:
    route: _Route
    s: FloatArray
    v: FloatArray
    v_des: float
    offset: FloatArray
    offset_rate: FloatArray
    length: float
    width: float
    valid: NDArray[np.bool_]
    _states: tuple[FloatArray, FloatArray, FloatArray] | None = None

    def states(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Positions ``(T, 2)``, wrapped headings ``(T,)`` and velocities ``(T, 2)`` (cached)."""
        if self._states is None:
            self._states = self._compute_states()
        return self._states

    def _compute_states(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        pos, yaw = self.route.pose(self.s, self.offset)
        tangent = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
        along = self.v  # the offset point moves at the controlled speed (see _simulate)
        vel = along[:, None] * tangent + self.offset_rate[:, None] * normal
        return pos, wrap_angle(yaw), vel


def _lateral_offset(
    rng: np.random.Generator, cfg: SyntheticConfig, t: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """A smooth lateral offset bounded by ``cfg.lateral_noise`` and its time derivative."""
    amp = rng.uniform(0.0, cfg.lateral_noise)
    weights = rng.dirichlet(np.ones(3)) * amp
    omega = 2 * np.pi / rng.uniform(*cfg.lateral_noise_period_range, size=3)
    phase = rng.uniform(0.0, 2 * np.pi, size=3)
    arg = omega[None, :] * t[:, None] + phase[None, :]
    off = np.sum(weights * np.sin(arg), axis=1)
    rate = np.sum(weights * omega * np.cos(arg), axis=1)
    return off, rate


def _discs(pos: FloatArray, yaw: FloatArray, length: float, width: float) -> FloatArray:
    """Centres ``(T, 3, 2)`` of three discs of radius ``width / 2`` covering a vehicle box."""
    reach = max(length / 2 - width / 2, 0.0)
    d = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    k = np.array([-reach, 0.0, reach])
    return np.asarray(pos[:, None, :] + k[None, :, None] * d[:, None, :], dtype=np.float64)


def _overlaps(a: _Vehicle, b: _Vehicle, cfg: SyntheticConfig) -> bool:
    both = a.valid & b.valid
    if not both.any():
        return False
    pa, ya, _ = a.states()
    pb, yb, _ = b.states()
    da = _discs(pa[both], ya[both], a.length, a.width)
    db = _discs(pb[both], yb[both], b.length, b.width)
    dist = np.linalg.norm(da[:, :, None, :] - db[:, None, :, :], axis=-1)
    return bool(np.any(dist < (a.width + b.width) / 2 + cfg.min_clearance))


def _random_route(
    rng: np.random.Generator, lanes: Sequence[_Lane], start: int, min_length: float
) -> list[int]:
    ids = [start]
    total = 0.0
    while True:
        pts = lanes[ids[-1]].points
        total += float(np.sum(np.hypot(*np.diff(pts[:, :2], axis=0).T)))
        succ = lanes[ids[-1]].successors
        if total >= min_length or not succ:
            return ids
        ids.append(int(succ[int(rng.integers(len(succ)))]))


def _vehicle_on(
    rng: np.random.Generator,
    route: _Route,
    s0: float,
    v0: float,
    v_des: float,
    cfg: SyntheticConfig,
    t: FloatArray,
) -> _Vehicle:
    v0 = min(v0, float(np.interp(s0, route.s, route.v_allow)))
    off, rate = _lateral_offset(rng, cfg, t)
    s, v = _simulate(route, s0, v0, v_des, off, cfg)
    valid = (s >= cfg.edge_margin) & (s <= route.length - cfg.edge_margin)
    length = float(rng.uniform(*cfg.vehicle_length_range))
    width = float(rng.uniform(*cfg.vehicle_width_range))
    return _Vehicle(route, s, v, v_des, off, rate, length, width, valid)


def _place_target(
    rng: np.random.Generator, layout: _Layout, cfg: SyntheticConfig, t: FloatArray
) -> _Vehicle:
    cur = cfg.current_index
    intersection = layout.center is not None
    earliest = cur + max(1, cfg.future_steps // 12)
    latest = cur + max(1, cfg.future_steps // 2)
    for _ in range(50 * cfg.placement_attempts):
        group = layout.target_lanes[int(rng.integers(len(layout.target_lanes)))]
        lane = group[int(rng.integers(len(group)))]
        succ = layout.lanes[lane].successors
        ids = [lane]
        if succ:
            conn = succ[int(rng.integers(len(succ)))]
            ids += [conn, *layout.lanes[conn].successors[:1]]
        route = _make_route(layout.lanes, ids, cfg)
        v_des = float(rng.uniform(*cfg.speed_range))
        v0 = float(rng.uniform(*cfg.speed_range))
        if intersection:
            # Aim at an arrival step, estimating the distance with the mean of both speeds.
            arrival = int(rng.integers(earliest, latest + 1))
            guess = 0.5 * (v0 + v_des) * arrival * cfg.dt * rng.uniform(0.8, 1.2)
            s0 = float(route.lane_start[1] - guess)
        else:
            s0 = float(rng.uniform(cfg.edge_margin, route.length - cfg.edge_margin))
        if s0 < cfg.edge_margin:
            continue
        veh = _vehicle_on(rng, route, s0, v0, v_des, cfg, t)
        if not veh.valid.all():
            continue
        if intersection:
            entry = int(np.searchsorted(veh.s, route.lane_start[1]))
            if not earliest <= entry <= latest:
                continue
        return veh
    raise RuntimeError("could not place the target vehicle; check speed_range and road lengths")


def _maneuvers(
    layout: _Layout, target: _Vehicle, cfg: SyntheticConfig
) -> tuple[list[dict[str, Any]], str]:
    """Feasible manoeuvres of the target from its current state, and the chosen one."""
    cur = cfg.current_index
    first = target.route.lanes[0]
    succ = layout.lanes[first].successors
    options: list[tuple[str, list[int]]]
    if succ:
        options = [
            (str(layout.lanes[c].maneuver), [first, c, *layout.lanes[c].successors[:1]])
            for c in succ
        ]
        chosen = str(layout.lanes[target.route.lanes[1]].maneuver)
    else:
        options = [("keep", [first])]
        chosen = "keep"
    out: list[dict[str, Any]] = []
    s_cur, v_cur = float(target.s[cur]), float(target.v[cur])
    for name, ids in options:
        route = target.route if ids == target.route.lanes else _make_route(layout.lanes, ids, cfg)
        s, _ = _simulate(route, s_cur, v_cur, target.v_des, target.offset[cur:], cfg)
        end, _ = route.pose(s[-1:], target.offset[-1:])
        keep = route.s > s_cur
        start, _ = route.pose(np.array([s_cur]), np.zeros(1))
        path = np.concatenate([start, route.xy[keep]])
        out.append({"name": name, "path": path, "endpoint": end[0], "route": list(ids)})
    return out, chosen


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def _rotate(xy: FloatArray, rot: FloatArray, shift: FloatArray) -> FloatArray:
    return np.asarray(xy @ rot.T + shift, dtype=np.float64)


def generate_scene(seed: int | None = None, config: SyntheticConfig | None = None) -> Scene:
    """Generate one synthetic scene.

    Args:
        seed: seed of the scene's ``numpy.random.Generator``; ``config.seed`` when None. The same
            seed and config always give identical arrays.
        config: generator parameters; the defaults when None.

    Returns:
        A scene with ``source="synthetic"``, ``config.num_steps`` steps at ``1 / config.dt`` Hz,
        ``current_index = config.history_steps - 1``, one target (track 0, valid at every step)
        and the attributes described in the module docstring.

    Raises:
        RuntimeError: if the target cannot be placed (only with extreme configurations).
    """
    cfg = config if config is not None else SyntheticConfig()
    seed = cfg.seed if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    t = np.arange(cfg.num_steps, dtype=np.float64) * cfg.dt

    names = [name for name in LAYOUTS if cfg.layout_weights.get(name, 0.0) > 0]
    weights = np.array([cfg.layout_weights[name] for name in names], dtype=np.float64)
    layout_name = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    if layout_name == "straight":
        layout = _build_straight(rng, cfg)
    elif layout_name == "curved":
        layout = _build_curved(rng, cfg)
    else:
        layout = _build_intersection(rng, cfg, four_way=layout_name == "four_way")

    target = _place_target(rng, layout, cfg, t)
    vehicles = [target]
    n_wanted = int(rng.integers(cfg.num_vehicles[0], cfg.num_vehicles[1] + 1))
    lengths = np.array(
        [float(np.sum(np.hypot(*np.diff(ln.points[:, :2], axis=0).T))) for ln in layout.lanes]
    )
    horizon = cfg.speed_range[1] * cfg.num_steps * cfg.dt + 2 * cfg.edge_margin
    for _ in range((n_wanted - 1) * cfg.placement_attempts):
        if len(vehicles) >= n_wanted:
            break
        lane = int(rng.choice(len(layout.lanes), p=lengths / lengths.sum()))
        lane_len = float(lengths[lane])
        s0 = float(rng.uniform(min(cfg.edge_margin, lane_len), lane_len))
        ids = _random_route(rng, layout.lanes, lane, s0 + horizon)
        route = _make_route(layout.lanes, ids, cfg)
        veh = _vehicle_on(
            rng,
            route,
            s0,
            float(rng.uniform(*cfg.speed_range)),
            float(rng.uniform(*cfg.speed_range)),
            cfg,
            t,
        )
        if not veh.valid[cfg.current_index]:
            continue
        if any(_overlaps(veh, other, cfg) for other in vehicles):
            continue
        vehicles.append(veh)

    maneuvers, chosen = _maneuvers(layout, target, cfg)

    # Random rigid transform of the whole scene into world coordinates.
    angle = float(rng.uniform(-np.pi, np.pi)) if cfg.random_rotation else 0.0
    shift = rng.uniform(-cfg.world_offset, cfg.world_offset, size=2)
    c, s_ = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s_], [s_, c]])

    num_a, num_t = len(vehicles), cfg.num_steps
    position = np.zeros((num_a, num_t, 2))
    heading = np.zeros((num_a, num_t))
    velocity = np.zeros((num_a, num_t, 2))
    size = np.zeros((num_a, num_t, 2))
    valid = np.zeros((num_a, num_t), dtype=bool)
    for i, veh in enumerate(vehicles):
        pos, yaw, vel = veh.states()
        m = veh.valid
        position[i, m] = _rotate(pos[m], rot, shift)
        heading[i, m] = wrap_angle(yaw[m] + angle)
        velocity[i, m] = vel[m] @ rot.T
        size[i, m] = (veh.length, veh.width)
        valid[i] = m

    def lane_world(points: FloatArray) -> FloatArray:
        xy = _rotate(points[:, :2], rot, shift)
        return np.concatenate([xy, wrap_angle(points[:, 2] + angle)[:, None]], axis=1)

    drivable = orient(
        shapely.affinity.affine_transform(
            layout.drivable, [rot[0, 0], rot[0, 1], rot[1, 0], rot[1, 1], shift[0], shift[1]]
        ),
        1.0,
    )
    polygons = list(drivable.geoms) if hasattr(drivable, "geoms") else [drivable]
    rings: list[FloatArray] = []
    for poly in polygons:
        rings.append(np.asarray(poly.exterior.coords, dtype=np.float64))
        rings += [np.asarray(hole.coords, dtype=np.float64) for hole in poly.interiors]

    scene_map = MapData(
        drivable_rings=tuple(rings),
        centerlines=tuple(lane_world(ln.points) for ln in layout.lanes),
        centerline_is_connector=np.array([ln.is_connector for ln in layout.lanes], dtype=bool),
        road_edges=tuple(r.copy() for r in rings),
        road_lines=tuple(_rotate(line, rot, shift) for line in layout.road_lines),
        road_line_types=tuple(layout.road_line_types),
        crosswalks=(),
    )
    for man in maneuvers:
        man["path"] = _rotate(man["path"], rot, shift)
        man["endpoint"] = _rotate(man["endpoint"][None, :], rot, shift)[0]
    center = None if layout.center is None else _rotate(layout.center[None, :], rot, shift)[0]

    tracks = Tracks(
        ids=tuple(f"veh_{i}" for i in range(num_a)),
        object_type=("VEHICLE",) * num_a,
        position=position,
        heading=heading,
        velocity=velocity,
        size=size,
        valid=valid,
    )
    return Scene(
        scenario_id=f"synthetic_{seed}",
        source="synthetic",
        map_name=f"synthetic_{layout.name}",
        timestamps=t,
        tracks=tracks,
        map=scene_map,
        target_indices=np.array([0], dtype=np.int64),
        current_index=cfg.current_index,
        sdc_index=None,
        attributes={
            "layout": layout.name,
            "maneuvers": {0: maneuvers},
            "chosen_maneuver": chosen,
            "routes": tuple(list(veh.route.lanes) for veh in vehicles),
            "intersection_center": center,
            "lanes_per_direction": dict(layout.lanes_per_direction),
            "seed": seed,
        },
    )


def generate_scenes(
    n: int, seed: int | None = None, config: SyntheticConfig | None = None
) -> list[Scene]:
    """Generate ``n`` scenes with independent seeds derived from ``seed``.

    Scene ``i`` equals ``generate_scene(k_i, config)`` for the ``i``-th integer ``k_i`` drawn from
    ``numpy.random.SeedSequence(seed)`` (its ``scenario_id`` records ``k_i``), so any scene can be
    regenerated on its own and runs with different base seeds do not overlap.

    Args:
        n: number of scenes (>= 0).
        seed: base seed; ``config.seed`` when None.
        config: generator parameters; the defaults when None.

    Returns:
        The scenes, in order.

    Raises:
        ValueError: if ``n`` is negative.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    cfg = config if config is not None else SyntheticConfig()
    base = cfg.seed if seed is None else int(seed)
    if n == 0:
        return []
    seeds = np.random.SeedSequence(base).generate_state(n, dtype=np.uint32)
    return [generate_scene(int(k), cfg) for k in seeds]


__all__ = [
    "CENTER_LINE_TYPE",
    "LANE_LINE_TYPE",
    "LAYOUTS",
    "MANEUVERS",
    "SyntheticConfig",
    "generate_scene",
    "generate_scenes",
]
