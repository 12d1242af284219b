"""Vehicles of the synthetic generator: routes, the driver model, placement and manoeuvres.

See the package docs for the speed controller, the lateral offset and the placement rules.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ontrack.data.scene import FloatArray
from ontrack.data.synthetic.config import SyntheticConfig
from ontrack.data.synthetic.roads import Lane, Layout
from ontrack.geometry.frames import wrap_angle


@dataclass
class Route:
    """Lanes driven one after the other, arc-length parametrised, with the speed cap."""

    lanes: list[int]
    xy: FloatArray  # (N, 2)
    yaw: FloatArray  # (N,) unwrapped
    s: FloatArray  # (N,)
    kappa: FloatArray  # (N,)
    lane_start: FloatArray  # arc length at which each lane of the route starts
    v_allow: FloatArray  # (N,) speed cap including braking ahead of curves

    def __post_init__(self) -> None:
        # Unit tangents at the samples, computed once: every pose lookup needs them.
        self._tangent = np.stack([np.cos(self.yaw), np.sin(self.yaw)], axis=1)
        self._lookup: tuple[list[float], ...] | None = None

    def lookup_tables(self) -> tuple[list[float], ...]:
        """``s``, ``v_allow`` and ``kappa`` as Python floats with the slope of each interval.

        For :func:`_interp_at` (slopes as numpy's interpolation computes them; an interval of
        zero length, never used, gets a non-finite slope). Built once per route.
        """
        if self._lookup is None:
            ds = np.diff(self.s)
            with np.errstate(divide="ignore", invalid="ignore"):
                va_slope = np.diff(self.v_allow) / ds
                kappa_slope = np.diff(self.kappa) / ds
            self._lookup = (
                self.s.tolist(),
                self.v_allow.tolist(),
                va_slope.tolist(),
                self.kappa.tolist(),
                kappa_slope.tolist(),
            )
        return self._lookup

    @property
    def length(self) -> float:
        """Route length, metres."""
        return float(self.s[-1])

    def pose(self, s: FloatArray, offset: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Positions ``(T, 2)`` and unwrapped yaw ``(T,)`` at arc lengths ``s`` (clamped).

        Between samples the route is the cubic Hermite curve through the sample positions with
        the sample headings as tangents, so positions and headings are smooth (a polyline would
        concentrate the turning at its vertices and make finite-difference accelerations spiky).
        """
        pos, yaw, _ = self.pose_and_tangent(s, offset)
        return pos, yaw

    def pose_and_tangent(
        self, s: FloatArray, offset: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`pose` and the unit tangent ``(T, 2)`` (cos, sin) of its yaw."""
        s = np.clip(s, self.s[0], self.s[-1])
        i = np.minimum(np.maximum(np.searchsorted(self.s, s, side="right") - 1, 0), len(self.s) - 2)
        h = self.s[i + 1] - self.s[i]
        u = ((s - self.s[i]) / h)[:, None]
        t0 = self._tangent[i] * h[:, None]
        t1 = self._tangent[i + 1] * h[:, None]
        p0, p1 = self.xy[i], self.xy[i + 1]
        # Shared terms are computed once; every sum keeps its order (the same bits as written
        # out in full).
        u2, u3 = u**2, u**3
        two_u3, three_u2, six_u2, six_u = 2 * u3, 3 * u2, 6 * u2, 6 * u
        pos = (
            (two_u3 - three_u2 + 1) * p0
            + (u3 - 2 * u2 + u) * t0
            + (-two_u3 + three_u2) * p1
            + (u3 - u2) * t1
        )
        der = (six_u2 - six_u) * p0 + (three_u2 - 4 * u + 1) * t0
        der = der + (-six_u2 + six_u) * p1 + (three_u2 - 2 * u) * t1
        raw = np.arctan2(der[:, 1], der[:, 0])
        yaw = self.yaw[i] + wrap_angle(raw - self.yaw[i])
        cos, sin = np.cos(yaw), np.sin(yaw)
        normal = np.stack([-sin, cos], axis=1)
        tangent = np.stack([cos, sin], axis=1)
        return np.asarray(pos + offset[:, None] * normal, dtype=np.float64), yaw, tangent


def make_route(lanes: Sequence[Lane], ids: Sequence[int], cfg: SyntheticConfig) -> Route:
    """The route through the lanes ``ids``, with curvature and the speed cap ahead of curves."""
    parts = [lanes[ids[0]].points]
    parts += [lanes[i].points[1:] for i in ids[1:]]
    pts = np.concatenate(parts)
    xy = pts[:, :2]
    yaw = np.unwrap(pts[:, 2])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    kappa = np.gradient(yaw, s) if len(s) > 1 else np.zeros(1)
    lane_lengths = [lanes[i].length for i in ids]
    lane_start = np.concatenate([[0.0], np.cumsum(lane_lengths)[:-1]])
    v_lim = np.minimum(
        cfg.speed_range[1], np.sqrt(cfg.max_lateral_accel / np.maximum(np.abs(kappa), 1e-9))
    )
    b = cfg.planning_decel_fraction * cfg.max_decel
    # A backward recurrence, run on Python floats: the same IEEE operations as on numpy scalars
    # (``x ** 2`` is ``pow`` in both), without their per-element overhead. Where both the cap
    # ahead and the cap here are the top speed, the step leaves the top speed unchanged:
    # sqrt(vmax ** 2 + 2 b ds) >= sqrt(vmax ** 2) >= vmax for ds >= 0 (rounding is monotone;
    # the last inequality is checked for this vmax), and min() then returns its first argument.
    # Such stretches (straight roads) are skipped.
    vmax = cfg.speed_range[1]
    skip = b >= 0 and math.sqrt(vmax**2) >= vmax
    lower = np.flatnonzero(v_lim != vmax)
    # below[i]: the last index <= i whose cap is not the top speed (-1 if none)
    below = np.full(len(v_lim), -1, dtype=np.int64)
    below[lower] = lower
    below = np.maximum.accumulate(below).tolist()
    cap = v_lim.tolist()
    ds = np.diff(s).tolist()  # >= 0: differences of a running sum of lengths
    i = len(cap) - 2
    while i >= 0:
        if skip and cap[i + 1] == vmax and cap[i] == vmax:
            i = below[i]
            continue
        cap[i] = min(cap[i], math.sqrt(cap[i + 1] ** 2 + 2 * b * ds[i]))
        i -= 1
    v_allow = np.array(cap, dtype=np.float64)
    return Route(list(ids), xy, yaw, s, kappa, lane_start, v_allow)


def layout_route(layout: Layout, ids: Sequence[int], cfg: SyntheticConfig) -> Route:
    """``make_route(layout.lanes, ids, cfg)``, built once per layout, lane ids and speed settings.

    Vehicles of a scene often drive the same lane sequence; the route is a pure function of the
    lanes and of the settings in the key, so the cached one is identical. Routes are never
    modified once built, so vehicles may share them.
    """
    key = (
        tuple(ids),
        cfg.speed_range[1],
        cfg.max_lateral_accel,
        cfg.planning_decel_fraction,
        cfg.max_decel,
    )
    route: Route | None = layout.routes.get(key)
    if route is None:
        route = layout.routes[key] = make_route(layout.lanes, ids, cfg)
    return route


def _interp_at(x: float, xp: Sequence[float], fp: Sequence[float], slope: Sequence[float]) -> float:
    """``np.interp(x, xp, fp)`` for one float, with numpy's arithmetic (the same bits).

    ``xp`` increasing (ties allowed), ``fp`` the same length, both non-empty, ``slope[j]`` the
    value of ``(fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])``; ``x`` outside ``xp`` takes the end
    value, NaN stays NaN (unless ``xp`` has one point). For the step-by-step controller, where
    a numpy call per scalar would cost more than the arithmetic.
    """
    n = len(xp)
    if n == 1:  # numpy returns the only value, even for NaN
        return fp[0]
    if x != x:  # NaN
        return x
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    j = bisect_right(xp, x) - 1  # the last j with xp[j] <= x, as numpy's search finds it
    if j == n - 1 or xp[j] == x:
        return fp[j]
    res = slope[j] * (x - xp[j]) + fp[j]
    if res != res:  # numpy tries the other end when one direction gives NaN
        res = slope[j] * (x - xp[j + 1]) + fp[j + 1]
        if res != res and fp[j] == fp[j + 1]:
            res = fp[j]
    return res


def _simulate(
    route: Route,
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
    # A forward recurrence, run on Python floats (the same IEEE operations as on numpy scalars,
    # lookups with numpy's interpolation formula) without the per-step numpy overhead.
    dt = cfg.dt
    tau, max_accel, neg_max_decel = cfg.speed_time_constant, cfg.max_accel, -cfg.max_decel
    rs, va, va_slope, rk, rk_slope = route.lookup_tables()
    off = np.asarray(offset, dtype=np.float64).tolist()
    sp, vp = float(s0), float(v0)
    s, v = [sp], [vp]
    for t in range(1, len(off)):
        cap = _interp_at(sp + vp * dt, rs, va, va_slope)
        target = min(v_des, cap)
        if target >= vp:
            acc = min((target - vp) / tau, max_accel)
        else:
            acc = max((target - vp) / dt, neg_max_decel)
        vn = max(vp + acc * dt, 0.0)
        mid_kappa = _interp_at(sp + 0.5 * vp * dt, rs, rk, rk_slope)
        factor = 1.0 - mid_kappa * 0.5 * (off[t - 1] + off[t])
        sp = sp + 0.5 * (vp + vn) * dt / factor
        vp = vn
        s.append(sp)
        v.append(vp)
    return np.array(s, dtype=np.float64), np.array(v, dtype=np.float64)


@dataclass
class Vehicle:
    """One simulated vehicle: its route, arc length and speed per step, offset and size."""

    route: Route
    s: FloatArray
    v: FloatArray
    v_des: float
    offset: FloatArray
    offset_rate: FloatArray
    length: float
    width: float
    valid: NDArray[np.bool_]
    _states: tuple[FloatArray, FloatArray, FloatArray] | None = None
    _disc_centres: FloatArray | None = None

    def states(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Positions ``(T, 2)``, wrapped headings ``(T,)`` and velocities ``(T, 2)`` (cached)."""
        if self._states is None:
            self._states = self._compute_states()
        return self._states

    @property
    def reach(self) -> float:
        """Distance from the centre to the outer disc centres (see :func:`_discs`)."""
        return max(self.length / 2 - self.width / 2, 0.0)

    def discs(self) -> FloatArray:
        """Footprint disc centres ``(T, 3, 2)`` at every step (see :func:`_discs`; cached)."""
        if self._disc_centres is None:
            pos, yaw, _ = self.states()
            self._disc_centres = _discs(pos, yaw, self.length, self.width)
        return self._disc_centres

    def _compute_states(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        pos, yaw, tangent = self.route.pose_and_tangent(self.s, self.offset)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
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


def overlaps(a: Vehicle, b: Vehicle, cfg: SyntheticConfig) -> bool:
    """True if the footprints of ``a`` and ``b`` come closer than ``min_clearance``."""
    return overlaps_any(a, [b], cfg)


def overlaps_any(a: Vehicle, others: Sequence[Vehicle], cfg: SyntheticConfig) -> bool:
    """True if ``a`` overlaps any of ``others`` (:func:`overlaps` with each, in one pass).

    The footprints are discs (see :func:`_discs`); two vehicles overlap where they are both
    valid and two of their discs are closer than the sum of the radii plus ``min_clearance``.
    """
    if not others:
        return False
    widths = np.array([b.width for b in others])
    reaches = np.array([b.reach for b in others])
    limits = (a.width + widths) / 2 + cfg.min_clearance
    # Disc centres lie within ``reach`` of the vehicle's centre, so at steps whose centres are
    # farther apart than both reaches plus the limit no disc pair comes close; the margin (1 mm)
    # is far above rounding, so only steps that cannot decide the answer are left out.
    near = a.reach + reaches + limits + 1e-3
    d = a.states()[0][None] - np.stack([b.states()[0] for b in others])
    both = a.valid[None] & np.stack([b.valid for b in others])
    steps = both & (d[..., 0] ** 2 + d[..., 1] ** 2 <= (near * near)[:, None])
    for k in np.flatnonzero(steps.any(axis=1)).tolist():
        da, db = a.discs()[steps[k]], others[k].discs()[steps[k]]
        dist = np.linalg.norm(da[:, :, None, :] - db[:, None, :, :], axis=-1)
        if np.any(dist < limits[k]):
            return True
    return False


def random_route(
    rng: np.random.Generator, lanes: Sequence[Lane], start: int, min_length: float
) -> list[int]:
    """Lane ids from ``start`` along random successors until ``min_length`` metres."""
    ids = [start]
    total = 0.0
    while True:
        total += lanes[ids[-1]].length
        succ = lanes[ids[-1]].successors
        if total >= min_length or not succ:
            return ids
        ids.append(int(succ[int(rng.integers(len(succ)))]))


def vehicle_on(
    rng: np.random.Generator,
    route: Route,
    s0: float,
    v0: float,
    v_des: float,
    cfg: SyntheticConfig,
    t: FloatArray,
) -> Vehicle:
    """Simulate a vehicle on ``route`` from arc length ``s0`` at speed ``v0``."""
    v0 = min(v0, float(np.interp(s0, route.s, route.v_allow)))
    off, rate = _lateral_offset(rng, cfg, t)
    s, v = _simulate(route, s0, v0, v_des, off, cfg)
    valid = (s >= cfg.edge_margin) & (s <= route.length - cfg.edge_margin)
    length = float(rng.uniform(*cfg.vehicle_length_range))
    width = float(rng.uniform(*cfg.vehicle_width_range))
    return Vehicle(route, s, v, v_des, off, rate, length, width, valid)


def place_target(
    rng: np.random.Generator, layout: Layout, cfg: SyntheticConfig, t: FloatArray
) -> Vehicle:
    """The target: valid at every step and, at intersections, entering it in the future."""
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
        route = layout_route(layout, ids, cfg)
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
        veh = vehicle_on(rng, route, s0, v0, v_des, cfg, t)
        if not veh.valid.all():
            continue
        if intersection:
            entry = int(np.searchsorted(veh.s, route.lane_start[1]))
            if not earliest <= entry <= latest:
                continue
        return veh
    raise RuntimeError("could not place the target vehicle; check speed_range and road lengths")


def maneuvers_of(
    layout: Layout, target: Vehicle, cfg: SyntheticConfig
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
        if ids == target.route.lanes:
            # The controller is Markov: from the current state on the target's own route it
            # repeats the target's steps exactly.
            route, s = target.route, target.s[cur:]
        else:
            route = layout_route(layout, ids, cfg)
            s, _ = _simulate(route, s_cur, v_cur, target.v_des, target.offset[cur:], cfg)
        end, _ = route.pose(s[-1:], target.offset[-1:])
        keep = route.s > s_cur
        start, _ = route.pose(np.array([s_cur]), np.zeros(1))
        path = np.concatenate([start, route.xy[keep]])
        out.append({"name": name, "path": path, "endpoint": end[0], "route": list(ids)})
    return out, chosen
