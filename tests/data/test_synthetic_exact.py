"""The fast paths of synthetic generation and map resampling against their definitions.

Scenes must stay bit for bit what they were (measured results depend on them), so each shortcut
is checked for exact equality with the plain computation it replaces: numpy's own ``np.interp``,
the speed-cap recurrence written out, the overlap test over every step, and a polyline resampled
on its own (plus shapely's interpolation for the geometry itself).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import LineString

from ontrack.data.samples.polyline_resampling import resample_polylines
from ontrack.data.synthetic import SyntheticConfig
from ontrack.data.synthetic.roads import (
    Layout,
    build_curved,
    build_intersection,
    build_straight,
)
from ontrack.data.synthetic.vehicles import (
    _discs,
    _interp_at,
    make_route,
    overlaps,
    overlaps_any,
    random_route,
    vehicle_on,
)


def _bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_interp_at_matches_numpy_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    for trial in range(300):
        n = int(rng.integers(1, 12))
        xp = np.sort(rng.uniform(-5, 5, n))
        if n > 3 and trial % 3 == 0:
            xp[2] = xp[1]  # a tie
        fp = rng.normal(size=n) * 10
        if trial % 5 == 0:
            fp[rng.integers(n)] = np.inf  # numpy's NaN fallback path
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = (np.diff(fp) / np.diff(xp)).tolist()
        queries = np.concatenate([rng.uniform(-6, 6, 20), xp, [np.nan, xp[0], xp[-1]]])
        for x in queries.tolist():
            expected = float(np.interp(x, xp, fp))
            got = _interp_at(x, xp.tolist(), fp.tolist(), slope)
            assert (math.isnan(expected) and math.isnan(got)) or (
                np.float64(expected).tobytes() == np.float64(got).tobytes()
            ), (x, xp, fp)


def _layouts(cfg: SyntheticConfig) -> list[Layout]:
    rng = np.random.default_rng(3)
    return [
        build_straight(rng, cfg),
        build_curved(rng, cfg),
        build_intersection(rng, cfg, four_way=False),
        build_intersection(rng, cfg, four_way=True),
    ]


@pytest.mark.parametrize("top_speed", [15.0, 13.7])
def test_speed_cap_equals_the_plain_backward_recurrence(top_speed: float) -> None:
    cfg = SyntheticConfig(speed_range=(3.0, top_speed))
    rng = np.random.default_rng(1)
    b = cfg.planning_decel_fraction * cfg.max_decel
    for layout in _layouts(cfg):
        for _ in range(10):
            ids = random_route(rng, layout.lanes, int(rng.integers(len(layout.lanes))), 250.0)
            route = make_route(layout.lanes, ids, cfg)
            # the definition, one numpy scalar at a time
            expected = np.minimum(
                top_speed,
                np.sqrt(cfg.max_lateral_accel / np.maximum(np.abs(route.kappa), 1e-9)),
            )
            ds = np.diff(route.s)
            for i in range(len(expected) - 2, -1, -1):
                expected[i] = min(expected[i], math.sqrt(expected[i + 1] ** 2 + 2 * b * ds[i]))
            assert _bits(route.v_allow, expected)


def test_overlap_test_equals_the_test_over_every_step() -> None:
    cfg = SyntheticConfig()
    rng = np.random.default_rng(2)
    t = np.arange(cfg.num_steps) * cfg.dt
    answers = []
    for layout in _layouts(cfg):
        vehicles = []
        for _ in range(12):
            lane = int(rng.integers(len(layout.lanes)))
            ids = random_route(rng, layout.lanes, lane, 200.0)
            route = make_route(layout.lanes, ids, cfg)
            s0 = float(rng.uniform(0.0, layout.lanes[lane].length))
            v0, v_des = (float(x) for x in rng.uniform(*cfg.speed_range, size=2))
            vehicles.append(vehicle_on(rng, route, s0, v0, v_des, cfg, t))
        for i, a in enumerate(vehicles):
            pair_answers = []
            for b in vehicles[:i]:
                both = a.valid & b.valid
                pa, ya, _ = a.states()
                pb, yb, _ = b.states()
                da = _discs(pa[both], ya[both], a.length, a.width)
                db = _discs(pb[both], yb[both], b.length, b.width)
                dist = np.linalg.norm(da[:, :, None, :] - db[:, None, :, :], axis=-1)
                limit = (a.width + b.width) / 2 + cfg.min_clearance
                expected = bool(np.any(dist < limit))
                assert overlaps(a, b, cfg) == expected
                pair_answers.append(expected)
            assert overlaps_any(a, vehicles[:i], cfg) == any(pair_answers)
            answers += pair_answers
    assert any(answers) and not all(answers)  # both outcomes were exercised


def test_resampled_polylines_do_not_depend_on_their_batch() -> None:
    rng = np.random.default_rng(4)
    lines = []
    for k in range(40):
        p = np.cumsum(rng.normal(size=(int(rng.integers(0, 25)), 2)) * 3, axis=0)
        if k % 7 == 0 and len(p) > 3:
            p[2] = p[1]  # a repeated point
        if k % 11 == 0 and len(p) > 0:
            p[0, 1] = np.nan
        lines.append((p, bool(k % 2)))
    together = resample_polylines(lines, 1.0)
    for line, got in zip(lines, together, strict=True):
        (alone,) = resample_polylines([line], 1.0)
        assert (got is None) == (alone is None)
        if got is not None and alone is not None:
            assert _bits(got[0], alone[0]) and _bits(got[1], alone[1])


def test_resampled_points_lie_on_the_polyline_every_spacing() -> None:
    rng = np.random.default_rng(5)
    spacing = 0.7
    for closed in (False, True):
        for _ in range(10):
            p = np.cumsum(rng.normal(size=(int(rng.integers(2, 15)), 2)) * 4, axis=0)
            (res,) = resample_polylines([(p, closed)], spacing)
            assert res is not None
            xy, unit = res
            ring = np.concatenate([p, p[:1]]) if closed else p
            line = LineString(ring)
            s = np.arange(len(xy)) * spacing
            if not closed:  # an open polyline also ends at its end point
                s[-1] = min(s[-1], line.length)
            oracle = np.array([line.interpolate(d).coords[0] for d in s])
            np.testing.assert_allclose(xy, oracle, atol=1e-9)
            np.testing.assert_allclose(np.hypot(unit[:, 0], unit[:, 1]), 1.0, atol=1e-12)
