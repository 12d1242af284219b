"""The whole-scene attack and its export, against the sample-level attack and external readers.

Expected values come from :func:`ontrack.attack.attack_sample` on the sample cut from the
original scene (the path ``evaluate --attack`` takes), from the in-memory bent scene, and from
av2's and MetaDrive's own loaders.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from ontrack.attack import attack_sample
from ontrack.attack.export import MANIFEST_COLUMNS, export_attacked_scenes, export_id
from ontrack.attack.scene_warp import warp_scene
from ontrack.data.readers import read_scenes
from ontrack.data.samples import AgentSample, SampleConfig, extract_samples, resample_scene
from ontrack.data.sources import load_samples
from ontrack.io import OutputExistsError

SOURCES = (
    "nuscenes-prediction-samples/nuscenes_0",
    "waymo-scenarionet",
    "argoverse2/forecasting_scenarios",
)
VARIANTS = (("smooth_turn", 3.0), ("double_turn", -2.0), ("ripple_road", 1.0))


def _first_samples(root: Path, count: int = 1) -> list[tuple[object, AgentSample]]:
    out = []
    for scene in read_scenes(root):
        scene = resample_scene(scene, 10.0)
        samples, _ = extract_samples(scene, SampleConfig())
        out.extend((scene, s) for s in samples[:count])
        if len(out) >= count:
            return out
    return out


def _agents_agree(a: AgentSample, b: AgentSample) -> float:
    """Largest difference over the agents of ``a`` matched in ``b`` by their current position.

    The other agents are the nearest at the current step: of the bent scene for ``b``, of the
    original one for ``a``, so the farthest one or two may be others (at most 2 unmatched).
    """
    worst = 0.0
    unmatched = 0
    np.testing.assert_allclose(b.agent_position[0], a.agent_position[0], atol=2e-4)
    for i in np.flatnonzero(a.agent_valid[:, -1]):
        d = np.abs(b.agent_position[:, -1] - a.agent_position[i, -1]).max(1)
        d = np.where(b.agent_valid[:, -1], d, np.inf)
        j = int(np.argmin(d))
        if d[j] >= 1e-3:
            unmatched += 1
            continue
        both = a.agent_valid[i] & b.agent_valid[j]
        turn = np.angle(np.exp(1j * (a.agent_heading[i][both] - b.agent_heading[j][both])))
        worst = max(
            worst,
            float(np.abs(a.agent_position[i][both] - b.agent_position[j][both]).max()),
            float(np.abs(turn).max()),
            float(np.abs(a.agent_velocity[i][both] - b.agent_velocity[j][both]).max()),
        )
    assert unmatched <= 2, f"{unmatched} agents of the attacked sample have no partner"
    return worst


def _on_edges(points: np.ndarray, edges: np.ndarray) -> float:
    """Largest distance from ``points`` to the segments ``edges[:, 0] -> edges[:, 1]``."""
    lines = shapely.MultiLineString([e[:2].astype(np.float64) for e in edges])
    return float(shapely.distance(shapely.points(points.astype(np.float64)), lines).max())


def _nearest(query: np.ndarray, points: np.ndarray) -> float:
    return float(np.sqrt(((query[:, None] - points[None]) ** 2).sum(-1).min(1)).max())


@pytest.mark.parametrize("source", SOURCES)
@pytest.mark.parametrize(
    "protocol,speed",
    [("faithful", False), ("faithful", True), ("paper", False), ("s-attack", None)],
)
def test_bent_scene_gives_the_attacked_sample(
    sample_data: Path, source: str, protocol: str, speed: bool | None
) -> None:
    ((scene, sample),) = _first_samples(sample_data / source)
    target, current = sample.extras["target_index"], sample.extras["current_index"]
    for kind, power in VARIANTS:
        expected = attack_sample(sample, kind, power, protocol=protocol, speed_correction=speed)
        bent, scale = warp_scene(
            scene, target, current, kind, power, protocol=protocol, speed_correction=speed
        )
        (got,), _ = extract_samples(bent, SampleConfig())
        assert scale == pytest.approx(expected.extras["attack_speed_scale"], abs=1e-6)
        assert _agents_agree(expected, got) < 2e-4
        np.testing.assert_allclose(got.future, expected.future, atol=2e-4)
        # the map boundary within 150 m (away from the 200 m crop circle) is the same curve:
        # every edge midpoint of one lies on the other (the pieces may differ where an edge's
        # length is a multiple of the 0.5 m cut, up to rounding)
        mid_a = expected.area_edges[:, :2].mean(1)
        mid_b = got.area_edges[:, :2].mean(1)
        near_a, near_b = np.hypot(*mid_a.T) < 150, np.hypot(*mid_b.T) < 150
        assert _on_edges(mid_a[near_a], got.area_edges) < 1e-3
        assert _on_edges(mid_b[near_b], expected.area_edges) < 1e-3
        if protocol != "paper":
            lines = expected.centerline_points
            assert _nearest(lines[np.hypot(*lines.T) < 150], got.centerline_points) < 1e-3


def test_power_zero_gives_the_scene_back(sample_data: Path) -> None:
    ((scene, sample),) = _first_samples(sample_data / SOURCES[0])
    bent, scale = warp_scene(
        scene, sample.extras["target_index"], sample.extras["current_index"], "smooth_turn", 0.0
    )
    assert scale == 1.0
    assert bent.tracks.position is scene.tracks.position
    assert bent.map is scene.map


def test_unknown_kind_and_invalid_target_are_refused(sample_data: Path) -> None:
    ((scene, sample),) = _first_samples(sample_data / SOURCES[0])
    target, current = sample.extras["target_index"], sample.extras["current_index"]
    with pytest.raises(ValueError, match="kind"):
        warp_scene(scene, target, current, "zigzag", 1.0)
    with pytest.raises(ValueError, match="paper protocol never corrects"):
        warp_scene(
            scene, target, current, "smooth_turn", 1.0, protocol="paper", speed_correction=True
        )
    with pytest.raises(ValueError, match="s-attack protocol always corrects"):
        warp_scene(
            scene, target, current, "smooth_turn", 1.0, protocol="s-attack", speed_correction=False
        )
    invalid = int(np.flatnonzero(~scene.tracks.valid[:, current])[0])
    with pytest.raises(ValueError, match="not valid at the current step"):
        warp_scene(scene, invalid, current, "smooth_turn", 1.0)


@pytest.fixture(scope="module")
def exports(sample_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for source in SOURCES:
        path = tmp_path_factory.mktemp("attack-export") / "out"
        export_attacked_scenes(sample_data / source, path, VARIANTS[:2], limit=2, progress=False)
        out[source] = path
    return out


@pytest.mark.parametrize("source", SOURCES)
def test_export_reads_back_as_the_bent_samples(
    sample_data: Path, exports: dict[str, Path], source: str
) -> None:
    out = exports[source]
    manifest = pq.read_table(out / "attack_manifest.parquet").to_pylist()
    assert tuple(pq.read_schema(out / "attack_manifest.parquet").names) == MANIFEST_COLUMNS
    assert len(manifest) == 2 * len(VARIANTS[:2]) or len(manifest) == len(VARIANTS[:2])
    loaded = load_samples(out, read_cache=False)
    assert loaded.listing_skipped == []
    by_id = {s.sample_id: s for s in loaded.samples}
    assert set(by_id) == {row["export_id"] for row in manifest}
    originals = {s.sample_id: (sc, s) for sc, s in _first_samples(sample_data / source, 2)}
    for row in manifest:
        assert row["export_id"] == export_id(row["sample_id"], row["kind"], row["power"])
        assert "#" in row["export_id"] and ":" in row["export_id"]
        scene, sample = originals[row["sample_id"]]
        bent, _ = warp_scene(
            scene,
            sample.extras["target_index"],
            sample.extras["current_index"],
            row["kind"],
            row["power"],
        )
        (expected,), _ = extract_samples(bent, SampleConfig())
        got = by_id[row["export_id"]]
        assert got.scenario_id == row["export_id"]
        assert got.track_id == sample.track_id
        assert _agents_agree(expected, got) < 2e-4
        np.testing.assert_allclose(got.future, expected.future, atol=2e-4)
        np.testing.assert_allclose(got.origin, sample.origin, atol=1e-9)


def test_export_never_overwrites(exports: dict[str, Path], sample_data: Path) -> None:
    with pytest.raises(OutputExistsError):
        export_attacked_scenes(
            sample_data / SOURCES[0], exports[SOURCES[0]], VARIANTS[:1], limit=1, progress=False
        )


def test_av2_exports_load_with_av2(exports: dict[str, Path]) -> None:
    from av2.datasets.motion_forecasting.scenario_serialization import (
        load_argoverse_scenario_parquet,
    )
    from av2.map.map_api import ArgoverseStaticMap

    folders = sorted((exports[SOURCES[2]] / "av2").iterdir())
    assert folders
    for folder in folders:
        (parquet,) = folder.glob("scenario_*.parquet")
        (map_json,) = folder.glob("log_map_archive_*.json")
        scenario = load_argoverse_scenario_parquet(parquet)
        assert "#" in scenario.scenario_id
        assert [t.category.value for t in scenario.tracks].count(3) == 1
        static = ArgoverseStaticMap.from_json(map_json)
        assert static.vector_drivable_areas and static.vector_lane_segments


#: A Python with MetaDrive installed (its own environment: MetaDrive pulls Panda3D, pygame and
#: OpenCV, about 1 GB, so it is not a dependency of ontrack).
METADRIVE_PYTHON = os.environ.get("ONTRACK_METADRIVE_PYTHON")

_SANITY = """
import pickle, sys
from metadrive.scenario.scenario_description import ScenarioDescription
for path in sys.argv[1:]:
    with open(path, "rb") as f:
        ScenarioDescription.sanity_check(pickle.load(f), check_self_type=True, valid_check=True)
print(len(sys.argv) - 1)
"""


@pytest.mark.skipif(
    METADRIVE_PYTHON is None,
    reason="MetaDrive's sanity check needs ONTRACK_METADRIVE_PYTHON: a Python with "
    "metadrive-simulator installed in its own venv (it is not an ontrack dependency)",
)
def test_scenarionet_exports_pass_metadrive_sanity_check(exports: dict[str, Path]) -> None:
    files = [
        str(p)
        for source in SOURCES[:2]
        for p in sorted((exports[source] / "scenarionet").glob("sd_*.pkl"))
    ]
    assert files
    done = subprocess.run(
        [str(METADRIVE_PYTHON), "-c", _SANITY, *files], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(len(files))


def test_scenarionet_exports_hold_only_plain_types(exports: dict[str, Path]) -> None:
    """MetaDrive's type rule, checked here too: native containers, str, numbers, arrays."""
    allowed = (int, float, str, np.ndarray, dict, list, tuple, type(None), bool)

    def check(value: object, where: str) -> None:
        assert isinstance(value, allowed), f"{where}: {type(value).__name__}"
        if isinstance(value, dict):
            for k, v in value.items():
                check(v, f"{where}.{k}")
        elif isinstance(value, list | tuple):
            for i, v in enumerate(value):
                check(v, f"{where}[{i}]")

    path = next((exports[SOURCES[0]] / "scenarionet").glob("sd_*.pkl"))
    with path.open("rb") as f:
        raw = pickle.load(f)
    check(raw, "scenario")
    assert raw["metadata"]["ontrack"]["export_id"] == raw["id"]
    assert json.dumps(raw["metadata"]["ontrack"])


def test_s_attack_export_uses_its_powers_and_the_speed_correction(
    sample_data: Path, tmp_path: Path
) -> None:
    """``all`` / a bare kind mean the protocol's powers (-9..9 except 0) on the command line."""
    from ontrack.cli import main

    out = tmp_path / "s-attack"
    source = str(sample_data / SOURCES[0])
    argv = ["attack", "export", source, "--out", str(out), "--variants", "ripple_road"]
    assert main([*argv, "--attack-protocol", "s-attack", "--limit", "1", "--json"]) == 0
    manifest = pq.read_table(out / "attack_manifest.parquet").to_pydict()
    assert sorted(manifest["power"]) == [p for p in range(-9, 10) if p != 0]
    assert set(manifest["protocol"]) == {"s-attack"}
    assert all(0 < s <= 1 for s in manifest["speed_scale"])
