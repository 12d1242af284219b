"""Waymo Open Motion through ScenarioNet: road edges as the map boundary, end to end.

Independent checks: counts come from the raw pickles (plain ``pickle``), signed distances from
a shapely oracle (distance to the road-edge lines; sign from the side of the nearest segment,
and at a shared vertex the half-plane rule: left of both lines at a left turn, of either at a
right turn), written here without the library's pseudo-normals.
"""

from __future__ import annotations

import pickle
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
import torch

from ontrack import RoadEdges, signed_distance
from ontrack.cli.data import inspect_source
from ontrack.data.batch import POLYLINE_TYPES
from ontrack.data.cache import sample_from_arrays, samples_to_arrays
from ontrack.data.readers._geometry import join_polyline_chains, orient_road_edges
from ontrack.data.readers.scenarionet import read_scenarionet_pickle
from ontrack.data.samples import (
    AgentSample,
    SampleConfig,
    SceneContext,
    collate_samples,
    extract_samples,
    to_agent,
)
from ontrack.data.scene import Scene
from ontrack.data.synthetic import generate_scene
from ontrack.losses.offroad import offroad_loss
from ontrack.maps.boundary import DrivableArea, OrientedBoundary
from ontrack.metrics.functional import compute_metrics
from tests.real_maps import EDGE_TYPES, oracle_signed_distance, waymo_road_edges


@pytest.fixture(scope="module")
def waymo_files(sample_data: Path) -> list[Path]:
    files = sorted((sample_data / "waymo-scenarionet").glob("*.pkl"))
    if len(files) != 2:
        pytest.fail(f"expected the 2 Waymo scenarios under {sample_data}/waymo-scenarionet")
    return files


@pytest.fixture(scope="module")
def raw(waymo_files: list[Path]) -> list[dict[str, Any]]:
    out = []
    for f in waymo_files:
        with f.open("rb") as handle:
            out.append(pickle.load(handle))
    return out


@pytest.fixture(scope="module")
def scenes(waymo_files: list[Path]) -> list[Scene]:
    return [read_scenarionet_pickle(f) for f in waymo_files]


@pytest.fixture(scope="module")
def samples80(scenes: list[Scene]) -> list[AgentSample]:
    cfg = SampleConfig(future_steps=80)
    return [s for scene in scenes for s in extract_samples(scene, cfg)[0]]


def _directed_segments(polylines: Any) -> Counter[tuple[float, ...]]:
    return Counter(
        tuple(np.concatenate([a, b]).tolist())
        for p in polylines
        for a, b in zip(np.asarray(p)[:-1], np.asarray(p)[1:], strict=True)
    )


def _free_ends(polylines: list[np.ndarray]) -> np.ndarray:
    ends = [
        np.stack([p[0], p[-1]])
        for p in polylines
        if not (len(p) > 3 and np.array_equal(p[0], p[-1]))
    ]
    return np.concatenate(ends) if ends else np.zeros((0, 2))


def _random_points_near_edges(
    sample: AgentSample, scene: Scene, count: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Random agent-frame points within 20 m of the road edges (not within 1e-3 m of an end).

    Points stay within 120 m of the origin, so the 200 m crop of the sample's edges keeps the
    nearest edge of each (the crop contract: ``|p - c| + |phi| <= radius``).
    """
    rng = np.random.default_rng(seed)
    lines = [
        to_agent(np.asarray(e, dtype=np.float64), sample.origin, np.asarray(sample.yaw))
        for e in scene.map.road_edges
    ]
    ends = _free_ends(lines)
    union = shapely.MultiLineString(lines)
    kept: list[np.ndarray] = []
    while sum(len(k) for k in kept) < count:
        cand = rng.uniform(-120.0, 120.0, size=(4 * count, 2))
        cand = cand[np.hypot(cand[:, 0], cand[:, 1]) <= 120.0]
        near = shapely.distance(union, shapely.points(cand)) <= 20.0
        far_from_ends = np.ones(len(cand), dtype=bool)
        if len(ends):
            gap = np.linalg.norm(cand[:, None] - ends[None], axis=-1).min(1)
            far_from_ends = gap > 1e-3
        kept.append(cand[near & far_from_ends])
    points = np.concatenate(kept)[:count]
    return points, oracle_signed_distance(points, lines)


# ------------------------------------------------------------------------------ the reader


def test_reader_keeps_waymo_map_features(raw: list[dict[str, Any]], scenes: list[Scene]) -> None:
    for scenario, scene in zip(raw, scenes, strict=True):
        types = Counter(f["type"] for f in scenario["map_features"].values())
        assert scene.map.drivable_rings == ()
        assert scene.attributes["drivable_area_source"] == "road_edges"
        assert scene.attributes["road_edge_orientation_rule"] == "source"
        stored = waymo_road_edges(scenario)
        assert len(stored) == sum(types[t] for t in EDGE_TYPES)
        merged = scene.attributes["road_edges_joined"]
        assert merged > 0 and len(scene.map.road_edges) == len(stored) - merged
        # joined head to tail, never reversed: the same directed segments as stored
        assert _directed_segments(scene.map.road_edges) == _directed_segments(stored)
        others = Counter(scene.map.other_polyline_types)
        assert others == Counter(
            {t: types[t] for t in ("LANE_BIKE_LANE", "DRIVEWAY", "STOP_SIGN") if types[t]}
        )
        stop_signs = [
            p
            for p, t in zip(scene.map.other_polylines, scene.map.other_polyline_types, strict=True)
            if t == "STOP_SIGN"
        ]
        assert all(p.shape == (1, 2) for p in stop_signs)
        assert len(scene.map.crosswalks) == types["CROSSWALK"]
        assert scene.current_index == scenario["metadata"]["current_time_index"] == 10
        ids = [scene.tracks.ids[i] for i in scene.target_indices]
        assert ids == [str(k) for k in scenario["metadata"]["tracks_to_predict"]]


def test_source_orientation_puts_vehicle_futures_on_the_road(
    raw: list[dict[str, Any]], scenes: list[Scene]
) -> None:
    """The measurement behind keeping Waymo's orientation (see the reader's module docs)."""
    inside = {"source": 0, "reversed": 0}
    total = 0
    for scene in scenes:
        c = scene.current_index
        assert c is not None
        tr = scene.tracks
        lines = [np.asarray(e) for e in scene.map.road_edges]
        for t in scene.target_indices:
            if tr.object_type[t] != "VEHICLE":
                continue
            future = tr.position[t, c + 1 :][tr.valid[t, c + 1 :]]
            total += len(future)
            inside["source"] += int((oracle_signed_distance(future, lines) < 0).sum())
            flipped = [ln[::-1].copy() for ln in lines]
            inside["reversed"] += int((oracle_signed_distance(future, flipped) < 0).sum())
    assert total > 1000
    assert inside == {"source": total, "reversed": 0}


def test_nearest_lane_vote_would_break_a_chain(
    raw: list[dict[str, Any]], scenes: list[Scene]
) -> None:
    """On the stored polylines the vote reverses road edge 142 of scene 8a34..., the middle of
    a stored chain: its predecessor ends where it starts and its successor starts where it
    ends, so the stored orientation is the consistent one. (The vote runs on the polylines
    within 30 m, the reach of its sight lines: the whole map takes ~20 s.)
    """
    scenario, scene = raw[0], scenes[0]
    ids = [k for k, f in scenario["map_features"].items() if f["type"] in EDGE_TYPES]
    edges = waymo_road_edges(scenario)
    i = ids.index("142")
    assert any(np.array_equal(e[-1], edges[i][0]) for e in edges)
    assert any(np.array_equal(e[0], edges[i][-1]) for e in edges)
    line = shapely.LineString(edges[i])
    near = [e for j, e in enumerate(edges) if j != i and line.distance(shapely.LineString(e)) <= 30]
    _, info = orient_road_edges([edges[i], *near], scene.map.centerlines, max_distance=30.0)
    assert info[0].decided and info[0].reversed
    assert info[0].left_fraction < 0.7  # a weak majority
    # the reader keeps it as stored, inside the chain it was joined into
    assert _directed_segments([edges[i]]) <= _directed_segments(scene.map.road_edges)


def _side(points: np.ndarray, lines: list[np.ndarray]) -> np.ndarray:
    edges = RoadEdges.from_polylines([lines], dtype=torch.float64)
    return signed_distance(torch.as_tensor(points)[None], edges)[0].numpy()


def test_joining_chains_fixes_the_sign_at_sharp_joints() -> None:
    # a road edge turning left by 135 degrees at (10, 0), cut into two pieces at the corner
    a = np.array([[0.0, 0.0], [10.0, 0.0]])
    b = np.array([[10.0, 0.0], [10.0 - 5.0 * np.sqrt(0.5), 5.0 * np.sqrt(0.5)]])
    probes = np.array([[10.5, -0.05], [10.3, 0.4], [11.0, 0.2]])  # off road, nearest the joint
    (joined,), merged = join_polyline_chains([a, b])
    assert merged == 1 and joined.shape == (3, 2)
    truth = oracle_signed_distance(probes, [joined])
    assert (truth > 0).all()
    np.testing.assert_allclose(_side(probes, [joined]), truth, atol=1e-12)
    # kept apart, the joint is two free ends and the tie decides the sign
    apart = _side(probes, [a, b])
    assert (np.sign(apart) != np.sign(truth)).any()


def test_join_rules() -> None:
    sq = [np.array(p, dtype=float) for p in ([[0, 0], [1, 0]], [[1, 0], [1, 1]], [[1, 1], [0, 1]])]
    loop = [*sq, np.array([[0.0, 1.0], [0.0, 0.0]])]
    (ring,), merged = join_polyline_chains(loop)
    assert merged == 3 and len(ring) == 5 and np.array_equal(ring[0], ring[-1])  # closed
    fork = [sq[0], np.array([[1.0, 0.0], [2.0, 0.0]]), np.array([[1.0, 0.0], [1.0, -1.0]])]
    out, merged = join_polyline_chains(fork)
    assert merged == 0 and len(out) == 3  # two successors: ambiguous, left apart
    out, merged = join_polyline_chains([sq[1], sq[0]])  # order of the first piece kept
    assert merged == 1 and np.array_equal(out[0], [[0, 0], [1, 0], [1, 1]])


# ------------------------------------------------------------------------------ samples


def test_windows_short_history_and_horizons(
    raw: list[dict[str, Any]], scenes: list[Scene], samples80: list[AgentSample]
) -> None:
    for cfg in (SampleConfig(), SampleConfig(future_steps=80)):
        got = [s for scene in scenes for s in extract_samples(scene, cfg)[0]]
        assert len(got) == 16
        assert all(s.future.shape == (cfg.future_steps, 2) for s in got)
        expected_points = 0
        for scenario in raw:
            c = scenario["metadata"]["current_time_index"]
            for tid in scenario["metadata"]["tracks_to_predict"]:
                valid = np.asarray(scenario["tracks"][tid]["state"]["valid"]) > 0
                expected_points += int(valid[c + 1 : c + 1 + cfg.future_steps].sum())
        assert sum(int(s.future_valid.sum()) for s in got) == expected_points
    other = POLYLINE_TYPES.index("OTHER")
    pieces = [(s.polyline_type == other) & s.polyline_valid.any(1) for s in samples80]
    assert sum(int(k.sum()) for k in pieces) > 0  # bike lanes, driveways, stop signs
    for scene in scenes:  # stop signs: one point each, no direction (none in a window here)
        ctx = SceneContext.build(scene, SampleConfig())
        pointlike = (np.abs(ctx.poly_dir).sum(1) == 0) & (ctx.poly_type == other)
        assert int(pointlike.sum()) == scene.map.other_polyline_types.count("STOP_SIGN") > 0
    for s in samples80:
        assert s.extras["map_kind"] == "road_edges"
        assert s.extras["history_steps_available"] == 11
        assert not s.agent_valid[:, :10].any()  # 10 padded steps before the recording
        assert s.agent_valid[0, -1]


def test_inspect_report_on_waymo(waymo_files: list[Path]) -> None:
    report, _ = inspect_source(str(waymo_files[0].parent))
    assert report["windows"] == 16 and report["skipped"] == {}
    assert report["map_kinds"] == {"road_edges": 16}
    assert report["short_history"] == 16
    vehicles = report["future_on_drivable_by_type"]["VEHICLE"]
    assert vehicles["windows"] == 15 and vehicles["future_on_drivable_fraction"] >= 0.99
    (entry,) = report["sources"].values()
    assert entry["map_kinds"] == {"road_edges": 16} and entry["short_history"] == 16


# ------------------------------------------------------------------------------ map boundary


def test_open_edges_survive_crop_frames_cache_and_collation(
    scenes: list[Scene], samples80: list[AgentSample]
) -> None:
    sample, scene = samples80[0], scenes[0]
    world = RoadEdges.from_polylines([list(scene.map.road_edges)], dtype=torch.float64)
    origin = torch.as_tensor(sample.origin).reshape(1, 2)
    yaw = torch.as_tensor([sample.yaw], dtype=torch.float64)
    local = world.crop(origin, 200.0).to_agent_frame(origin, yaw).edge_arrays(0)
    np.testing.assert_array_equal(sample.area_edges, local.astype(np.float32))
    # the open ends keep their one-sided normals: the right normal of the end segment
    checked = 0
    lines = [
        to_agent(np.asarray(e), sample.origin, np.asarray(sample.yaw)) for e in scene.map.road_edges
    ]
    for line in lines:
        if len(line) > 3 and np.array_equal(line[0], line[-1]):
            continue
        for at, a, b in ((0, line[0], line[1]), (1, line[-2], line[-1])):
            close = (np.abs(local[:, 0] - a) < 1e-9).all(1) & (np.abs(local[:, 1] - b) < 1e-9).all(
                1
            )
            row = np.flatnonzero(close)
            if len(row) == 0:
                continue  # cropped away
            unit = (b - a) / np.linalg.norm(b - a)
            np.testing.assert_allclose(local[row, 2 + at], [[unit[1], -unit[0]]] * len(row))
            checked += 1
    assert checked >= 8  # the open ends within the crop of this sample
    # the shard arrays and the collated batch carry the edges bit for bit
    cfg = SampleConfig(future_steps=80)
    back = [sample_from_arrays(samples_to_arrays(samples80, cfg), i) for i in range(16)]
    batch = collate_samples(back, dtype=torch.float32)
    assert type(batch.area) is RoadEdges
    assert batch.map_kind == ("road_edges",) * 16
    for i, s in enumerate(samples80):
        np.testing.assert_array_equal(batch.area.edge_arrays(i).astype(np.float32), s.area_edges)


def test_sign_beyond_the_free_ends(scenes: list[Scene]) -> None:
    """Past a free end the side is that of the end segment's line (WOSAC's convention)."""
    for scene in scenes:
        lines = [np.asarray(e, dtype=np.float64) for e in scene.map.road_edges]
        probes, expect, owner = [], [], []
        for k, line in enumerate(lines):
            if len(line) > 3 and np.array_equal(line[0], line[-1]):
                continue
            for tip, seg, beyond in (
                (line[-1], line[-1] - line[-2], 1.0),
                (line[0], line[1] - line[0], -1.0),
            ):
                unit = seg / np.linalg.norm(seg)
                left = np.array([-unit[1], unit[0]])
                for offset in (0.2, -0.2):
                    probes.append(tip + beyond * 0.05 * unit + offset * left)
                    expect.append(-np.sign(offset))  # left of the oriented line: road
                    owner.append(k)
        points = np.asarray(probes)
        oracle = oracle_signed_distance(points, lines)
        own = shapely.distance(
            [shapely.LineString(lines[k]) for k in owner], shapely.points(points)
        )
        # the probe's own tip is its nearest boundary point
        tip_distance = np.hypot(0.05, 0.2)
        mine = (np.abs(np.abs(oracle) - own) < 1e-9) & (np.abs(own - tip_distance) < 1e-9)
        assert mine.sum() > 20
        edges = RoadEdges.from_polylines([lines], dtype=torch.float64)
        got = signed_distance(torch.as_tensor(points)[None], edges)[0].numpy()
        np.testing.assert_allclose(got[mine], oracle[mine], atol=1e-3)
        assert (np.sign(got[mine]) == np.asarray(expect)[mine]).all()


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_offroad_loss_and_metrics_equal_the_shapely_oracle(
    scenes: list[Scene],
    samples80: list[AgentSample],
    dtype: torch.dtype,
    backend: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Numba is the CPU default; the torch backend is the path GPUs take."""
    monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", backend)
    modes, steps = 2, 80
    scene_of = {s.scenario_id: s for s in scenes}
    batch = collate_samples(samples80, dtype=dtype)
    preds, oracles = [], []
    for i, s in enumerate(samples80):
        pts, phi = _random_points_near_edges(s, scene_of[s.scenario_id], modes * steps, seed=i)
        preds.append(pts.reshape(modes, steps, 2))
        oracles.append(phi.reshape(modes, steps))
    pred = torch.tensor(np.stack(preds), dtype=dtype, requires_grad=True)
    phi = np.stack(oracles)
    got = signed_distance(pred, batch.area).detach().double().numpy()
    worst = float(np.abs(got - phi).max())
    print(f"worst |signed distance - shapely oracle| ({dtype}, {backend}): {worst:.2e} m")
    assert worst <= 1e-3
    margin = 0.5
    loss = offroad_loss(pred, batch.area, margin)
    expected = np.maximum(phi + margin, 0.0).sum(-1)
    np.testing.assert_allclose(loss.detach().double().numpy(), expected, atol=1e-3, rtol=1e-6)
    loss.mean().backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all()
    assert bool((pred.grad.abs().sum(-1) > 0).any())
    metrics = compute_metrics(
        ["offroad", "offroad_point_rate"], pred.detach(), area=batch.area, offroad_margin=margin
    )
    np.testing.assert_allclose(
        metrics["offroad"].value.double().numpy(), expected.mean(1), atol=1e-3, rtol=1e-6
    )
    np.testing.assert_allclose(
        metrics["offroad_point_rate"].value.double().numpy(), (phi > 0).mean((1, 2)), atol=1e-9
    )


def test_drivable_area_wins_and_agrees_with_road_edges() -> None:
    """A scene with both kinds uses its drivable area; its road edges give the same values."""
    scene = generate_scene(5)
    assert scene.map.drivable_rings and scene.map.road_edges
    both, _ = extract_samples(scene)
    edges_only, _ = extract_samples(replace(scene, map=replace(scene.map, drivable_rings=())))
    assert [s.extras["map_kind"] for s in both] == ["drivable_area"] * len(both)
    assert [s.extras["map_kind"] for s in edges_only] == ["road_edges"] * len(both)
    area = collate_samples(both, dtype=torch.float64)
    edges = collate_samples(edges_only, dtype=torch.float64)
    assert type(area.area) is DrivableArea and type(edges.area) is RoadEdges
    points = torch.as_tensor(
        np.random.default_rng(0).uniform(-60, 60, size=(len(both), 4000, 2)), dtype=torch.float64
    )
    a = signed_distance(points, area.area)
    b = signed_distance(points, edges.area)
    assert float((a - b).abs().max()) <= 1e-4
    mixed = collate_samples([both[0], edges_only[0]], dtype=torch.float64)
    assert type(mixed.area) is OrientedBoundary
    m = signed_distance(points[:1].expand(2, -1, -1).contiguous(), mixed.area)
    assert float((m[0] - a[0]).abs().max()) <= 1e-12 and float((m[1] - b[0]).abs().max()) <= 1e-12
