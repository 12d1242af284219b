"""Fixtures for the dataset-reader tests: the real sample data, read once per session.

The data location comes from ``ONTRACK_SAMPLE_DATA``. If it is unset or incomplete the tests
*fail* with a message saying so: real-data tests must never pass by being skipped.

Oracles live here too, written against shapely directly (not against the readers' own helpers):
the even-odd fill of rings is tested by counting, per point, the ring polygons that contain it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon, shape
from shapely.geometry.base import BaseGeometry

from ontrack.data.readers import ReadReport
from ontrack.data.readers.argoverse2 import read_av2_log, read_av2_scenario
from ontrack.data.readers.nuscenes_maps import iter_nuscenes_scenes
from ontrack.data.readers.scenarionet import iter_scenarionet_dir
from ontrack.data.scene import Scene

REQUIRED = (
    "nuscenes-prediction-samples",
    "nuscenes-mini-scenes",
    "nuscenes-drivable-area",
    "argoverse2/forecasting_scenarios",
    "argoverse2/logs",
    "waymo-scenarionet",
)


@pytest.fixture(scope="session")
def sample_data() -> Path:
    """Root of the real sample data (``ONTRACK_SAMPLE_DATA``); fails loudly when absent."""
    value = os.environ.get("ONTRACK_SAMPLE_DATA")
    if not value:
        pytest.fail(
            "ONTRACK_SAMPLE_DATA is not set. The dataset-reader tests need the shared sample data: "
            "export ONTRACK_SAMPLE_DATA=/path/to/shared/data (the .ci/run script sets it). "
            "These tests are never skipped."
        )
    root = Path(value)
    missing = [d for d in REQUIRED if not (root / d).is_dir()]
    if missing:
        pytest.fail(f"ONTRACK_SAMPLE_DATA={value} lacks {missing}: the reader tests need them")
    return root


@pytest.fixture(scope="session")
def prediction_read(sample_data: Path) -> tuple[list[Scene], ReadReport]:
    report = ReadReport()
    scenes = list(iter_scenarionet_dir(sample_data / "nuscenes-prediction-samples", report=report))
    return scenes, report


@pytest.fixture(scope="session")
def prediction_scenes(prediction_read: tuple[list[Scene], ReadReport]) -> list[Scene]:
    return prediction_read[0]


@pytest.fixture(scope="session")
def mini_read(sample_data: Path) -> tuple[list[Scene], ReadReport]:
    report = ReadReport()
    scenes = list(
        iter_nuscenes_scenes(
            sample_data / "nuscenes-mini-scenes",
            sample_data / "nuscenes-drivable-area",
            report=report,
        )
    )
    return scenes, report


@pytest.fixture(scope="session")
def mini_scenes(mini_read: tuple[list[Scene], ReadReport]) -> list[Scene]:
    return mini_read[0]


@pytest.fixture(scope="session")
def av2_scenario_dir(sample_data: Path) -> Path:
    dirs = sorted((sample_data / "argoverse2" / "forecasting_scenarios").iterdir())
    assert len(dirs) == 1
    return dirs[0]


@pytest.fixture(scope="session")
def av2_scenario(av2_scenario_dir: Path) -> Scene:
    return read_av2_scenario(av2_scenario_dir, backend="av2")


@pytest.fixture(scope="session")
def av2_log_dirs(sample_data: Path) -> list[Path]:
    return sorted(p for p in (sample_data / "argoverse2" / "logs").iterdir() if p.is_dir())


@pytest.fixture(scope="session")
def av2_logs(av2_log_dirs: list[Path]) -> list[Scene]:
    return [read_av2_log(d) for d in av2_log_dirs]


# ------------------------------------------------------------------------------------ oracles


def even_odd_contains(rings: Sequence[np.ndarray], xy: np.ndarray) -> np.ndarray:
    """Even-odd inside test by counting containing ring polygons (shapely as the oracle)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    count = np.zeros(len(xy), dtype=np.int64)
    for ring in rings:
        poly = Polygon(np.asarray(ring)[:, :2])
        count += shapely.contains_xy(poly, xy[:, 0], xy[:, 1])
    return count % 2 == 1


def av2_json_union(map_json: Path) -> BaseGeometry:
    """Union of an AV2 map's drivable polygons, read straight from the JSON."""
    data = json.loads(map_json.read_text())
    polys = [
        Polygon([[p["x"], p["y"]] for p in da["area_boundary"]]).buffer(0)
        for da in data["drivable_areas"].values()
    ]
    return shapely.unary_union(polys)


def geojson_area(path: Path) -> BaseGeometry:
    """A nuScenes GeoJSON drivable area, read straight from the file."""
    return shape(json.loads(path.read_text())).buffer(0)


def moving_vehicle_mask(scene: Scene, min_speed: float = 1.0) -> np.ndarray:
    """(A, T) valid steps of VEHICLE tracks whose speed exceeds ``min_speed`` m/s."""
    tr = scene.tracks
    vehicle = np.array([t == "VEHICLE" for t in tr.object_type])[:, None]
    speed = np.linalg.norm(tr.velocity, axis=-1)
    return np.asarray(tr.valid & vehicle & (speed > min_speed))


@pytest.fixture(scope="session")
def oracle() -> dict[str, Callable[..., object]]:
    return {
        "even_odd_contains": even_odd_contains,
        "av2_json_union": av2_json_union,
        "geojson_area": geojson_area,
        "moving_vehicle_mask": moving_vehicle_mask,
    }
