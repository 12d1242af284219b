"""Agent-centric sample extraction on every real source and on synthetic scenes."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch

from ontrack import Centerlines, DrivableArea, contains
from ontrack.data.samples import (
    AgentSample,
    SampleConfig,
    collate_samples,
    extract_samples,
    resample_scene,
    split_key,
    to_agent,
    to_world,
)
from ontrack.data.scene import Scene
from ontrack.data.synthetic import SyntheticConfig, generate_scene, generate_scenes

Extracted = dict[str, tuple[list[AgentSample], Counter[str], list[Scene]]]


def _extract(scenes: list[Scene], config: SampleConfig | None = None) -> Any:
    samples: list[AgentSample] = []
    skipped: Counter[str] = Counter()
    for s in scenes:
        got, sk = extract_samples(s, config)
        samples.extend(got)
        skipped.update(sk)
    return samples, skipped, scenes


@pytest.fixture(scope="session")
def extracted(
    prediction_scenes: list[Scene],
    mini_scenes: list[Scene],
    av2_scenario: Scene,
    av2_logs: list[Scene],
) -> Extracted:
    return {
        "nuscenes-prediction": _extract(prediction_scenes),
        "nuscenes-mini": _extract(mini_scenes),
        "av2-scenario": _extract([av2_scenario]),
        "av2-logs": _extract(av2_logs),
    }


def _fraction(samples: list[AgentSample]) -> float:
    batch = collate_samples(samples, dtype=torch.float64)
    inside = contains(batch.future, batch.area, mask=batch.future_valid)
    return float(inside.sum()) / float(batch.future_valid.sum())


def test_every_source_yields_windows(extracted: Extracted) -> None:
    for name, (samples, skipped, scenes) in extracted.items():
        print(f"{name}: {len(scenes)} scenes, {len(samples)} windows, skipped {dict(skipped)}")
        assert samples, name
    pred, skipped, _ = extracted["nuscenes-prediction"]
    assert len(pred) == 43 and not skipped  # one tracks_to_predict vehicle per file
    assert len(extracted["av2-scenario"][0]) == 2  # focal + one scored track
    logs, _, log_scenes = extracted["av2-logs"]
    per_log = Counter(s.scenario_id for s in logs)
    assert set(per_log) == {s.scenario_id for s in log_scenes}
    assert 200 <= len(logs) <= 1000
    mini, _, mini_scenes = extracted["nuscenes-mini"]
    assert {s.scenario_id for s in mini} == {s.scenario_id for s in mini_scenes}
    # windows of whole logs: 1 s stride, full 2 s history and 6 s future
    currents = {s.extras["current_index"] for s in logs}
    assert currents == set(range(20, 96, 10))


def test_future_on_drivable(extracted: Extracted, av2_logs: list[Scene]) -> None:
    pred = _fraction(extracted["nuscenes-prediction"][0])
    scen = _fraction(extracted["av2-scenario"][0])
    logs_all = _fraction(extracted["av2-logs"][0])
    mini = _fraction(extracted["nuscenes-mini"][0])
    covered_cfg = SampleConfig(max_future_centerline_distance=10.0)
    covered, skipped, _ = _extract(av2_logs, covered_cfg)
    logs_cov = _fraction(covered)
    print(
        f"future on drivable: nuScenes prediction {pred:.4f}, AV2 scenario {scen:.4f}, "
        f"AV2 logs all moving vehicles {logs_all:.4f}, within map coverage (future within 10 m "
        f"of a centreline) {logs_cov:.4f} ({len(covered)} windows, "
        f"{skipped['future leaves map coverage']} left out), nuScenes mini {mini:.4f}"
    )
    assert pred >= 0.99
    assert scen >= 0.99
    assert logs_cov >= 0.97
    assert logs_all >= 0.95  # vehicles entering unmapped lots/driveways, or off the map crop
    assert mini >= 0.95


def test_round_trip_and_world_positions(extracted: Extracted) -> None:
    rng = np.random.default_rng(0)
    for name, (samples, _, scenes) in extracted.items():
        by_id = {s.scenario_id: s for s in scenes}
        worst = 0.0
        for smp in samples:
            pts = rng.uniform(-150, 150, size=(60, 2))
            back = to_agent(
                to_world(pts, smp.origin, np.asarray(smp.yaw)), smp.origin, np.asarray(smp.yaw)
            )
            worst = max(worst, float(np.abs(back - pts).max()))
            scene = by_id[smp.scenario_id]
            t, c = smp.extras["target_index"], smp.extras["current_index"]
            fut_world = to_world(smp.future.astype(np.float64), smp.origin, np.asarray(smp.yaw))
            truth = scene.tracks.position[t, c + 1 : c + 61]
            err = np.abs(fut_world - truth)[smp.future_valid]
            assert err.max() < 1e-5, (name, smp.scenario_id, err.max())
            hist_world = to_world(
                smp.agent_position[0].astype(np.float64), smp.origin, np.asarray(smp.yaw)
            )
            v = smp.agent_valid[0]
            truth_h = scene.tracks.position[t, c - 20 : c + 1] if c >= 20 else None
            if truth_h is not None:
                assert np.abs(hist_world - truth_h)[v].max() < 1e-5
        assert worst < 1e-5, name
        # batched (torch) version through the AgentBatch helper
        batch = collate_samples(samples[:16]).to(dtype=torch.float32)
        assert batch.origin.dtype == torch.float64
        world = batch.to_world(batch.future)
        again = to_agent(world, batch.origin, batch.yaw)
        assert (again - batch.future.double()).abs().max() < 1e-5


def test_sample_contents(extracted: Extracted) -> None:
    cfg = SampleConfig()
    for name, (samples, _, _) in extracted.items():
        for s in samples[:50]:
            assert s.agent_position.shape == (cfg.num_agents, cfg.history_steps, 2)
            assert s.polyline_position.shape == (cfg.max_polylines, cfg.polyline_points, 2)
            assert s.future.shape == (cfg.future_steps, 2)
            assert s.agent_valid[0, -1]
            np.testing.assert_allclose(s.agent_position[0, -1], 0.0, atol=1e-6)
            assert abs(float(s.agent_heading[0, -1])) < 1e-6
            # padding is zero, never sentinel
            assert not s.agent_position[~s.agent_valid].any()
            assert not s.polyline_position[~s.polyline_valid].any()
            assert not s.future[~s.future_valid].any()
            # neighbours sorted by current distance
            now = s.agent_valid[:, -1]
            d = np.hypot(*s.agent_position[now, -1].T)
            assert np.all(np.diff(d) >= -1e-4)
            # polylines inside the window, nearest first, unit directions
            pv = s.polyline_valid
            p = s.polyline_position[pv]
            assert np.all(np.abs(p[:, 0] - 30.0) <= 50.0 + 1e-3)
            assert np.all(np.abs(p[:, 1]) <= 50.0 + 1e-3)
            np.testing.assert_allclose(
                np.linalg.norm(s.polyline_direction[pv], axis=-1), 1.0, atol=1e-5
            )
            # centrelines and area cropped to the map radius
            assert np.all(np.hypot(*s.centerline_points.T) <= cfg.map_radius + 1e-3)
            assert len(s.area_edges) > 0
        types = {int(t) for s in samples for t in s.polyline_type[s.polyline_valid.any(1)]}
        assert {0, 3} <= types, (name, types)  # lanes and road edges everywhere


def test_area_and_centerlines_match_containers(av2_scenario: Scene) -> None:
    samples, _ = extract_samples(av2_scenario)
    s = samples[0]
    origin = torch.as_tensor(s.origin).reshape(1, 2)
    yaw = torch.as_tensor([s.yaw], dtype=torch.float64)
    ref = (
        DrivableArea.from_rings([list(av2_scenario.map.drivable_rings)], dtype=torch.float64)
        .crop(origin, 200.0)
        .to_agent_frame(origin, yaw)
    )
    np.testing.assert_allclose(s.area_edges, ref.edge_arrays(0), atol=1e-4)
    cl = (
        Centerlines.from_polylines([list(av2_scenario.map.centerlines)], dtype=torch.float64)
        .crop(origin, 200.0)
        .to_agent_frame(origin, yaw)
    )
    m = cl.mask[0]
    np.testing.assert_allclose(s.centerline_points, cl.points[0][m].numpy(), atol=1e-4)
    dyaw = np.angle(np.exp(1j * (s.centerline_yaw - cl.yaw[0][m].numpy())))
    assert np.abs(dyaw).max() < 1e-5


def test_nuscenes_targets_start_inside(extracted: Extracted) -> None:
    samples = extracted["nuscenes-prediction"][0]
    batch = collate_samples(samples, dtype=torch.float64)
    assert contains(batch.start, batch.area).all()


def test_synthetic_extras_and_compliance() -> None:
    scenes = generate_scenes(12, seed=5)
    for scene in scenes:
        samples, skipped = extract_samples(scene)
        assert len(samples) == 1 and not skipped
        s = samples[0]
        mans = scene.attributes["maneuvers"][0]
        ends = np.stack([m["endpoint"] for m in mans])
        np.testing.assert_allclose(
            s.extras["maneuver_endpoints"], to_agent(ends, s.origin, np.asarray(s.yaw)), atol=1e-9
        )
        assert s.extras["maneuver_names"] == [m["name"] for m in mans]
        assert s.extras["chosen_maneuver"] in s.extras["maneuver_names"]
        chosen = s.extras["maneuver_names"].index(s.extras["chosen_maneuver"])
        # the chosen manoeuvre's endpoint is where the ground truth ends
        assert np.hypot(*(s.extras["maneuver_endpoints"][chosen] - s.future[-1])) < 1.0
    assert _fraction([extract_samples(sc)[0][0] for sc in scenes]) == 1.0


def test_skip_reasons_are_counted() -> None:
    scene = generate_scene(3)
    c = scene.current_index
    assert c is not None
    tr = scene.tracks
    valid = tr.valid.copy()
    valid[0, c] = False
    s1, k1 = extract_samples(replace(scene, tracks=replace(tr, valid=valid)))
    assert not s1 and k1 == Counter({"target not valid at current step": 1})
    short = replace(scene, current_index=tr.num_steps - 10)
    valid2 = tr.valid.copy()
    valid2[0] = True
    s2, k2 = extract_samples(replace(short, tracks=replace(tr, valid=valid2)))
    assert not s2 and k2 == Counter({"future shorter than horizon": 1})
    no_map = replace(scene, map=replace(scene.map, drivable_rings=(), road_edges=()))
    s3, k3 = extract_samples(no_map)
    assert not s3 and k3 == Counter({"no drivable area": 1})
    s4, _ = extract_samples(no_map, SampleConfig(require_drivable_area=False))
    assert len(s4) == 1 and s4[0].area_edges.shape == (0, 4, 2)
    assert s4[0].extras["map_kind"] == "none"
    edges_only = replace(scene, map=replace(scene.map, drivable_rings=()))
    s4b, k4b = extract_samples(edges_only)  # the road edges stand in for the missing rings
    assert [s.extras["map_kind"] for s in s4b] == ["road_edges"] and not k4b
    valid3 = tr.valid.copy()
    valid3[0, c + 1 :] = False
    s5, k5 = extract_samples(replace(scene, tracks=replace(tr, valid=valid3)))
    assert not s5 and k5 == Counter({"no valid future": 1})
    # moving-vehicle selection over a whole log counts every candidate it rejects
    log = replace(scene, current_index=None, target_indices=np.zeros(0, dtype=np.int64))
    s6, k6 = extract_samples(log, SampleConfig(window_stride=1))
    assert sum(k6.values()) + len(s6) == int(tr.valid[:, 20 : tr.num_steps - 60].sum())


def test_resampling_to_10hz_matches_subsampling() -> None:
    fine_cfg = SyntheticConfig(dt=0.05, history_steps=41, future_steps=120)
    fine = generate_scene(11, fine_cfg)
    assert abs(fine.sample_rate_hz - 20.0) < 1e-9
    coarse = resample_scene(fine, 10.0)
    assert abs(coarse.sample_rate_hz - 10.0) < 1e-9
    assert coarse.current_index == 20
    assert fine.current_index == 40
    sub = fine.tracks.position[:, ::2]
    both = coarse.tracks.valid & fine.tracks.valid[:, ::2]
    assert both[0].all()
    np.testing.assert_allclose(coarse.tracks.position[both], sub[both], atol=1e-9)
    samples, skipped = extract_samples(fine)
    assert len(samples) == 1 and not skipped
    s = samples[0]
    truth = fine.tracks.position[0, 42:162:2]
    fut = to_world(s.future.astype(np.float64), s.origin, np.asarray(s.yaw))
    assert np.abs(fut - truth).max() < 1e-5


def test_collate_shapes_and_masks(extracted: Extracted) -> None:
    samples = extracted["av2-logs"][0][:7] + extracted["nuscenes-prediction"][0][:5]
    batch = collate_samples(samples)
    assert batch.batch_size == 12
    assert batch.agent_position.shape == (12, 16, 21, 2)
    assert batch.polyline_position.shape == (12, 256, 20, 2)
    assert batch.area.mask.sum(1).tolist() == [len(s.area_edges) for s in samples]
    assert batch.centerlines.mask.sum(1).tolist() == [len(s.centerline_points) for s in samples]
    assert batch.future.dtype == torch.float32 and batch.origin.dtype == torch.float64
    assert batch.scenario_id == tuple(s.scenario_id for s in samples)
    with pytest.raises(ValueError, match="at least one sample"):
        collate_samples([])
    bad = replace(samples[0], future=np.zeros((30, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=r"samples\[1\]\.future"):
        collate_samples([samples[0], bad])


def test_split_key_groups_nuscenes_recordings(
    prediction_scenes: list[Scene], mini_scenes: list[Scene]
) -> None:
    keys = {split_key(s) for s in prediction_scenes}
    assert keys == {"nuscenes/scene-0103"}
    assert "nuscenes/scene-0103" in {split_key(s) for s in mini_scenes}
    assert split_key("abc", "av2") == "av2/abc"
