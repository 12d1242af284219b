"""Tests of the synthetic scene generator."""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections import Counter
from typing import Any

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from ontrack.data.scene import Scene
from ontrack.data.synthetic import (
    CENTER_LINE_TYPE,
    LAYOUTS,
    MANEUVERS,
    SyntheticConfig,
    generate_scene,
    generate_scenes,
)

DT = 0.1
NUM_SCENES = 100


@pytest.fixture(scope="module")
def scenes() -> list[Scene]:
    return generate_scenes(NUM_SCENES, seed=2024)


def _by_layout(scenes: list[Scene], *names: str) -> list[Scene]:
    return [sc for sc in scenes if sc.attributes["layout"] in names]


def _drivable(scene: Scene) -> Any:
    """Even-odd fill of the rings: the symmetric difference of the ring polygons."""
    polys = [Polygon(r) for r in scene.map.drivable_rings]
    return functools.reduce(lambda a, b: a.symmetric_difference(b), polys)


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def _assert_scene_equal(a: Scene, b: Scene) -> None:
    assert a.scenario_id == b.scenario_id
    for f in dataclasses.fields(a.tracks):
        va, vb = getattr(a.tracks, f.name), getattr(b.tracks, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert va == vb
    for f in dataclasses.fields(a.map):
        va, vb = getattr(a.map, f.name), getattr(b.map, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert len(va) == len(vb)
            for x, y in zip(va, vb, strict=True):
                np.testing.assert_array_equal(x, y)
    assert a.attributes["layout"] == b.attributes["layout"]
    assert a.attributes["chosen_maneuver"] == b.attributes["chosen_maneuver"]
    for ma, mb in zip(a.attributes["maneuvers"][0], b.attributes["maneuvers"][0], strict=True):
        assert ma["name"] == mb["name"]
        np.testing.assert_array_equal(ma["path"], mb["path"])
        np.testing.assert_array_equal(ma["endpoint"], mb["endpoint"])


# --- structure ----------------------------------------------------------------------------------


def test_scene_structure(scenes: list[Scene]) -> None:
    for sc in scenes:
        tr = sc.tracks
        a, t = tr.num_agents, tr.num_steps
        assert t == 81 and sc.current_index == 20 and sc.source == "synthetic"
        assert tr.position.shape == (a, t, 2) and tr.velocity.shape == (a, t, 2)
        assert tr.heading.shape == (a, t) and tr.size.shape == (a, t, 2)
        assert tr.valid.dtype == bool and tr.position.dtype == np.float64
        np.testing.assert_allclose(sc.timestamps, np.arange(t) * DT)
        assert sc.sample_rate_hz == pytest.approx(10.0)
        assert list(sc.target_indices) == [0]
        assert tr.valid[0].all(), "the target is observed at every step"
        assert tr.valid[:, sc.current_index].all(), "every vehicle is present at the current step"
        assert set(tr.object_type) == {"VEHICLE"} and len(set(tr.ids)) == a
        assert 4 <= a <= 10
        h = tr.heading[tr.valid]
        assert np.all((h > -np.pi) & (h <= np.pi))
        size = tr.size[tr.valid]
        assert np.all((size[:, 0] > 4.0) & (size[:, 0] < 5.0) & (np.abs(size[:, 1] - 1.9) < 0.15))
        m = sc.map
        assert len(m.centerlines) == len(m.centerline_is_connector)
        assert len(m.road_lines) == len(m.road_line_types)
        assert len(sc.attributes["routes"]) == a
        for c in m.centerlines:
            assert c.ndim == 2 and c.shape[1] == 3
            step = np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1)
            assert step.max() <= 1.0 + 1e-6 and step.min() > 0.5, "centrelines sampled ~1 m"
            assert np.all((c[:, 2] > -np.pi) & (c[:, 2] <= np.pi))


def test_determinism() -> None:
    cfg = SyntheticConfig()
    for seed in (0, 1, 17, 12345):
        _assert_scene_equal(generate_scene(seed, cfg), generate_scene(seed, cfg))
    a, b = generate_scene(3), generate_scene(4)
    same_shape = a.tracks.position.shape == b.tracks.position.shape
    assert not same_shape or not np.array_equal(a.tracks.position, b.tracks.position)
    assert not np.array_equal(a.map.drivable_rings[0], b.map.drivable_rings[0])


def test_generate_scenes_reproducible_and_distinct() -> None:
    first, again = generate_scenes(6, seed=9), generate_scenes(6, seed=9)
    for a, b in zip(first, again, strict=True):
        _assert_scene_equal(a, b)
    other = generate_scenes(6, seed=10)
    ids = {sc.scenario_id for sc in first}
    assert len(ids) == 6 and not ids & {sc.scenario_id for sc in other}
    # Each scene can be regenerated on its own from the seed it records.
    _assert_scene_equal(first[2], generate_scene(first[2].attributes["seed"]))
    assert generate_scenes(0, seed=1) == []
    with pytest.raises(ValueError, match="n must be"):
        generate_scenes(-1)


def test_config_seed_is_the_default() -> None:
    _assert_scene_equal(generate_scene(None, SyntheticConfig(seed=5)), generate_scene(5))


def test_all_layouts_appear_in_50_seeds() -> None:
    counts = Counter(sc.attributes["layout"] for sc in generate_scenes(50, seed=0))
    assert set(counts) == set(LAYOUTS), counts


def test_layout_weights_select_layouts() -> None:
    cfg = SyntheticConfig(layout_weights={"four_way": 1.0})
    assert {sc.attributes["layout"] for sc in generate_scenes(5, 1, cfg)} == {"four_way"}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"layout_weights": {"roundabout": 1.0}}, "unknown layouts"),
        ({"layout_weights": {"straight": 0.0}}, "positive sum"),
        ({"num_vehicles": (3, 2)}, "num_vehicles"),
        ({"speed_range": (0.0, 10.0)}, "speed_range"),
        ({"lateral_noise": 2.0}, "lateral_noise"),
        ({"max_accel": 0.0}, "max_accel must be positive"),
        ({"curve_radius_range": (5.0, 50.0)}, "curve_radius_range"),
        ({"lanes_per_direction_weights": (0.0, 0.0, 0.0)}, "positive sum"),
    ],
)
def test_config_validation(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SyntheticConfig(**changes)


def test_custom_horizon() -> None:
    cfg = SyntheticConfig(history_steps=11, future_steps=30, num_vehicles=(2, 3))
    for sc in generate_scenes(8, 4, cfg):
        assert sc.tracks.num_steps == 41 and sc.current_index == 10
        assert sc.tracks.valid[0].all()
        chosen = [
            m
            for m in sc.attributes["maneuvers"][0]
            if m["name"] == sc.attributes["chosen_maneuver"]
        ]
        np.testing.assert_allclose(chosen[0]["endpoint"], sc.tracks.position[0, -1], atol=1e-9)


# --- map ----------------------------------------------------------------------------------------


def test_rings_form_valid_polygons(scenes: list[Scene]) -> None:
    for sc in scenes:
        assert sc.map.drivable_rings
        for ring in sc.map.drivable_rings:
            assert ring.shape[1] == 2 and len(ring) >= 4
            np.testing.assert_array_equal(ring[0], ring[-1])
            assert Polygon(ring).is_valid
        area = _drivable(sc)
        assert area.is_valid and area.area > 0
        assert area.geom_type == "Polygon", "one connected drivable area per layout"


def test_road_edges_have_road_on_the_left(scenes: list[Scene]) -> None:
    eps = 0.05
    for sc in scenes[::4]:
        area = _drivable(sc)
        for edge in sc.map.road_edges:
            d = np.diff(edge, axis=0)
            length = np.linalg.norm(d, axis=1)
            keep = length > 4 * eps
            mid = (edge[:-1] + edge[1:])[keep] / 2
            left = np.stack([-d[keep, 1], d[keep, 0]], axis=1) / length[keep, None]
            inside_left = shapely.contains_xy(area, *(mid + eps * left).T)
            inside_right = shapely.contains_xy(area, *(mid - eps * left).T)
            assert inside_left.all() and not inside_right.any()


def test_connectors_flagged_only_at_intersections(scenes: list[Scene]) -> None:
    for sc in scenes:
        flags = sc.map.centerline_is_connector
        if sc.attributes["layout"] in ("t_intersection", "four_way"):
            assert flags.any() and not flags.all()
            center = sc.attributes["intersection_center"]
            for c in (c for c, f in zip(sc.map.centerlines, flags, strict=True) if f):
                # Connectors lie around the intersection and turn by 0 or +-90 degrees.
                assert np.linalg.norm(c[:, :2] - center, axis=1).max() < 60
                turn = abs(_wrap(np.array(c[-1, 2] - c[0, 2])))
                assert min(abs(turn), abs(turn - np.pi / 2)) < 1e-6
        else:
            assert not flags.any()
            assert sc.attributes["intersection_center"] is None


def test_routes_are_continuous(scenes: list[Scene]) -> None:
    for sc in scenes:
        cl = sc.map.centerlines
        for route in sc.attributes["routes"]:
            for a, b in itertools.pairwise(route):
                np.testing.assert_allclose(cl[a][-1, :2], cl[b][0, :2], atol=1e-9)
                assert abs(_wrap(np.array(cl[a][-1, 2] - cl[b][0, 2]))) < 1e-6


def test_centerlines_inside_and_right_hand_traffic(scenes: list[Scene]) -> None:
    for sc in scenes[::3]:
        inner = _drivable(sc).buffer(-1.0)
        centre = [
            LineString(line)
            for line, kind in zip(sc.map.road_lines, sc.map.road_line_types, strict=True)
            if kind == CENTER_LINE_TYPE
        ]
        centre_geom = shapely.union_all(centre)
        for c, is_conn in zip(sc.map.centerlines, sc.map.centerline_is_connector, strict=True):
            # (The first and last metres of lanes at the map's ends touch the cut.)
            assert shapely.contains_xy(inner, c[2:-2, 0], c[2:-2, 1]).all()
            if is_conn:
                continue
            # Driving on the right: the road's centre line is on the lane's left.
            pts = shapely.points(c[:, :2])
            nearest = shapely.get_coordinates(shapely.shortest_line(pts, centre_geom))[1::2]
            tangent = np.stack([np.cos(c[:, 2]), np.sin(c[:, 2])], axis=1)
            rel = nearest - c[:, :2]
            cross = tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]
            assert np.all(cross > 1.0)


# --- vehicles -----------------------------------------------------------------------------------


def test_positions_inside_drivable_area_with_margin(scenes: list[Scene]) -> None:
    worst = np.inf
    for sc in scenes:
        area = _drivable(sc)
        inner = area.buffer(-0.5)
        p = sc.tracks.position[sc.tracks.valid]
        assert shapely.contains_xy(inner, p[:, 0], p[:, 1]).all(), sc.scenario_id
        worst = min(worst, float(shapely.distance(shapely.points(p), area.boundary).min()))
    # Lanes are 3.5 m wide and the lateral offset stays below 0.25 m.
    assert worst > 1.4


def test_heading_follows_route(scenes: list[Scene]) -> None:
    for sc in scenes:
        tr = sc.tracks
        for i, route in enumerate(sc.attributes["routes"]):
            cl = np.concatenate([sc.map.centerlines[k] for k in route])
            m = tr.valid[i] & (np.linalg.norm(tr.velocity[i], axis=-1) > 0.5)
            pos = tr.position[i, m]
            d = np.linalg.norm(pos[:, None, :] - cl[None, :, :2], axis=-1)
            nearest = d.argmin(axis=1)
            off = shapely.distance(shapely.points(pos), LineString(cl[:, :2]))
            assert off.max() < 0.3, "within 0.3 m of the route centreline"
            err = np.abs(_wrap(tr.heading[i, m] - cl[nearest, 2]))
            assert err.max() < np.pi / 6
            # Heading agrees with the direction of motion, too.
            vel = tr.velocity[i, m]
            err_v = np.abs(_wrap(np.arctan2(vel[:, 1], vel[:, 0]) - tr.heading[i, m]))
            assert err_v.max() < 0.1


def test_kinematics_bounds(scenes: list[Scene]) -> None:
    cfg = SyntheticConfig()
    for sc in scenes:
        tr = sc.tracks
        for i in range(tr.num_agents):
            # Valid steps form one contiguous run starting at step 0.
            v_mask = tr.valid[i]
            n = int(v_mask.sum())
            assert v_mask[:n].all()
            if n < 3:
                continue
            p = tr.position[i, :n]
            vel = np.diff(p, axis=0) / DT
            speed = np.linalg.norm(vel, axis=1)
            assert speed.min() > cfg.speed_range[0] - 0.05
            assert speed.max() < cfg.speed_range[1] + 0.05
            accel = np.diff(speed) / DT
            assert np.abs(accel).max() < 3.0
            vc = (p[2:] - p[:-2]) / (2 * DT)
            ac = (p[2:] - 2 * p[1:-1] + p[:-2]) / DT**2
            lat = np.abs(vc[:, 0] * ac[:, 1] - vc[:, 1] * ac[:, 0]) / np.linalg.norm(vc, axis=1)
            assert lat.max() < 3.0
            # The velocity field agrees with finite differences of the positions.
            mid = (tr.velocity[i, 1:n] + tr.velocity[i, : n - 1]) / 2
            np.testing.assert_allclose(mid, vel, atol=0.15)


def test_vehicles_do_not_overlap(scenes: list[Scene]) -> None:
    for sc in scenes:
        tr = sc.tracks
        for t in range(tr.num_steps):
            idx = np.flatnonzero(tr.valid[:, t])
            boxes = []
            for i in idx:
                (x, y), yaw, (length, width) = tr.position[i, t], tr.heading[i, t], tr.size[i, t]
                corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length / 2, width / 2]
                rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
                boxes.append(Polygon(corners @ rot.T + [x, y]))
            for a in range(len(boxes)):
                for b in range(a + 1, len(boxes)):
                    assert not boxes[a].intersects(boxes[b]), (sc.scenario_id, t)


# --- manoeuvres ---------------------------------------------------------------------------------


def test_maneuvers_at_intersections(scenes: list[Scene]) -> None:
    inter = _by_layout(scenes, "t_intersection", "four_way")
    assert len(inter) >= 20
    chosen_counts: Counter[str] = Counter()
    for sc in inter:
        cur = sc.current_index
        mans = sc.attributes["maneuvers"][0]
        names = [m["name"] for m in mans]
        assert len(names) >= 2 and len(set(names)) == len(names)
        assert set(names) <= {"left", "straight", "right"}
        chosen = sc.attributes["chosen_maneuver"]
        chosen_counts[chosen] += 1
        assert chosen in names
        for m in mans:
            assert m["path"].ndim == 2 and m["path"].shape[1] == 2
            assert m["endpoint"].shape == (2,)
            # The path starts at the target's current position (up to the lateral offset) ...
            assert np.linalg.norm(m["path"][0] - sc.tracks.position[0, cur]) < 0.3
            # ... and the endpoint lies on it.
            assert LineString(m["path"]).distance(shapely.Point(m["endpoint"])) < 0.3
            if m["name"] == chosen:
                np.testing.assert_allclose(m["endpoint"], sc.tracks.position[0, -1], atol=1e-9)
        ends = np.array([m["endpoint"] for m in mans])
        gaps = np.linalg.norm(ends[:, None] - ends[None], axis=-1)[np.triu_indices(len(ends), 1)]
        assert gaps.min() > 2.0, "manoeuvres lead to distinct endpoints"
    assert set(chosen_counts) == {"left", "straight", "right"}


def test_target_reaches_intersection_in_future(scenes: list[Scene]) -> None:
    for sc in _by_layout(scenes, "t_intersection", "four_way"):
        route = sc.attributes["routes"][0]
        assert sc.map.centerline_is_connector[route[1]]
        incoming = sc.map.centerlines[route[0]]
        end = incoming[-1, :2]
        heading = np.array([np.cos(incoming[-1, 2]), np.sin(incoming[-1, 2])])
        along = (sc.tracks.position[0] - end) @ heading
        cur = sc.current_index
        assert along[cur] < 0, "before the intersection at the current step"
        assert along[-1] > 0, "inside or past the intersection at the end"


def test_keep_on_plain_roads(scenes: list[Scene]) -> None:
    plain = _by_layout(scenes, "straight", "curved")
    assert plain
    for sc in plain:
        (m,) = sc.attributes["maneuvers"][0]
        assert m["name"] == "keep" == sc.attributes["chosen_maneuver"]
        np.testing.assert_allclose(m["endpoint"], sc.tracks.position[0, -1], atol=1e-9)
    assert set(MANEUVERS) == {"left", "straight", "right", "keep"}


def test_target_lanes_vary(scenes: list[Scene]) -> None:
    lanes = Counter(sum(sc.attributes["lanes_per_direction"].values()) for sc in scenes)
    assert len(lanes) >= 3


def test_vehicles_leave_only_at_map_ends(scenes: list[Scene]) -> None:
    cfg = SyntheticConfig()
    left = 0
    for sc in scenes:
        tr = sc.tracks
        for i, route in enumerate(sc.attributes["routes"]):
            n = int(tr.valid[i].sum())
            if n == tr.num_steps:
                continue
            left += 1
            end = sc.map.centerlines[route[-1]][-1, :2]
            gap = np.linalg.norm(tr.position[i, n - 1] - end)
            assert gap < cfg.edge_margin + cfg.speed_range[1] * DT + 0.3
    assert left > 0


@pytest.mark.parametrize("layout", ["t_intersection", "four_way"])
def test_long_arms(layout: str) -> None:
    cfg = SyntheticConfig(layout_weights={layout: 1.0}, arm_length=250.0)
    for sc in generate_scenes(5, 3, cfg):
        tr = sc.tracks
        assert tr.valid[0].all()
        for i, route in enumerate(sc.attributes["routes"]):
            n = int(tr.valid[i].sum())
            if n < tr.num_steps:
                end = sc.map.centerlines[route[-1]][-1, :2]
                assert np.linalg.norm(tr.position[i, n - 1] - end) < 5.0
