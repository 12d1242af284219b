"""Rings the readers cannot use are counted with their reason; self-intersecting ones are filled
even-odd (never one lobe, as ``buffer(0)`` would keep)."""

from __future__ import annotations

import pickle
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import shapely
import torch

from ontrack.data.readers._geometry import (
    RING_PROBLEMS,
    open_ring,
    polygons_to_rings,
    ring_problem,
    usable_rings,
)
from ontrack.data.readers.scenarionet import read_scenarionet_pickle
from ontrack.data.samples import SampleConfig
from ontrack.data.samples.map_context import SceneContext
from ontrack.data.sources import load_samples
from ontrack.maps.queries import signed_distance

#: Bow-tie with lobes (0,0)-(0,4)-(4/3,4/3) and (2,0)-(2,2)-(4/3,4/3).
BOW_TIE = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 4.0]])
INSIDE = [(0.2, 1.0), (1.8, 1.0), (0.3, 3.0)]  # both lobes, by hand
OUTSIDE = [(1.5, 0.3), (5.0, 5.0), (1.0, -0.5)]


def _prediction_pickle(sample_data: Path) -> Path:
    return sorted((sample_data / "nuscenes-prediction-samples").glob("nuscenes_*/sd_*.pkl"))[0]


def _with_boundary_rings(sample_data: Path, tmp_path: Path, rings: dict[str, np.ndarray]) -> Path:
    raw = pickle.loads(_prediction_pickle(sample_data).read_bytes())
    for name, xy in rings.items():
        raw["map_features"][f"boundary_{name}"] = {
            "type": "ROAD_LINE_SOLID_SINGLE_WHITE",
            "polyline": xy,
        }
    out = tmp_path / "scene.pkl"
    out.write_bytes(pickle.dumps(raw))
    return out


def test_scenarionet_counts_every_unusable_boundary_ring(sample_data: Path, tmp_path: Path) -> None:
    far = np.array([1e4, 1e4])  # away from the scene, so its samples are unchanged
    bad = {
        "two_vertices": far + np.array([[0.0, 0.0], [1.0, 1.0]]),
        "repeated": far + np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0]]),
        "nan": far + np.array([[0.0, 0.0], [1.0, np.nan], [2.0, 0.0], [3.0, 3.0], [0.0, 3.0]]),
        "flat": far + np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]),
    }
    base = load_samples(_prediction_pickle(sample_data))
    loaded = load_samples(_with_boundary_rings(sample_data, tmp_path, bad))
    ((_, counts),) = loaded.counts.items()
    assert dict(counts.repairs) == {
        "dropped boundary ring: fewer than 3 distinct vertices": 2,
        "dropped boundary ring: non-finite vertex": 1,
        "dropped boundary ring: zero area": 1,
    }
    assert [s.sample_id for s in loaded.samples] == [s.sample_id for s in base.samples]
    np.testing.assert_array_equal(loaded.samples[0].area_edges, base.samples[0].area_edges)


def test_scenarionet_fills_a_bow_tie_ring_even_odd(sample_data: Path, tmp_path: Path) -> None:
    far = np.array([1e4, 1e4])
    scene = read_scenarionet_pickle(
        _with_boundary_rings(sample_data, tmp_path, {"bow": far + BOW_TIE})
    )
    assert not scene.attributes["repairs"]
    area = SceneContext.build(scene, SampleConfig()).area
    assert area is not None
    points = torch.as_tensor(np.array(INSIDE + OUTSIDE) + far, dtype=torch.float64)[None]
    sd = signed_distance(points, area)[0]
    assert (sd[:3] < 0).all() and (sd[3:] > 0).all()


def test_union_of_drivable_polygons_keeps_both_lobes_of_a_bow_tie() -> None:
    # Argoverse 2 drivable areas are unioned; the bow-tie must enter as its even-odd fill
    rings = polygons_to_rings([BOW_TIE, np.array([[5.0, 0.0], [6.0, 0.0], [6.0, 1.0]])])
    fill = shapely.unary_union([shapely.Polygon(r) for r in rings])
    # oracle: GEOS's make_valid of the bow-tie (its two lobes) plus the triangle
    oracle = shapely.unary_union(
        [shapely.make_valid(shapely.Polygon(BOW_TIE)), shapely.Polygon([(5, 0), (6, 0), (6, 1)])]
    )
    assert fill.symmetric_difference(oracle).area == pytest.approx(0.0, abs=1e-9)
    assert all(fill.contains(shapely.Point(p)) for p in INSIDE)
    assert not any(fill.contains(shapely.Point(p)) for p in OUTSIDE)


def test_usable_rings_reasons() -> None:
    kept, dropped = usable_rings(
        [BOW_TIE, np.array([[0.0, 0.0], [np.inf, 0.0], [1.0, 1.0]]), np.zeros((2, 2))], "test"
    )
    assert len(kept) == 1 and np.array_equal(kept[0], BOW_TIE)
    assert dict(dropped) == {
        "dropped test ring: non-finite vertex": 1,
        "dropped test ring: fewer than 3 distinct vertices": 1,
    }


def test_usable_rings_all_at_once_equal_ring_by_ring(sample_data: Path) -> None:
    """usable_rings treats all rings together; ring_problem / open_ring one by one agree."""
    raw = pickle.loads(_prediction_pickle(sample_data).read_bytes())
    rings = [
        np.asarray(f["polyline"])
        for fid, f in raw["map_features"].items()
        if str(fid).startswith("boundary_")
    ]
    rings += [np.asarray(f["polygon"]) for f in raw["map_features"].values() if "polygon" in f]
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    rings += [
        BOW_TIE,
        np.concatenate([square, square[:1] + 5e-7]),  # closing point within 1e-6 of the first
        np.concatenate([square, square[:1] + 2e-6]),  # ... and one just beyond
        np.repeat(square, 2, axis=0),  # every vertex twice
        np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),  # zero area
        np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, 0.0]]),
        np.zeros((0, 2)),
        square[:2],
    ]
    kept, dropped = usable_rings(rings, "test")
    problems = [ring_problem(r) for r in rings]
    expected = [open_ring(r) for r, p in zip(rings, problems, strict=True) if p is None]
    assert len(rings) > 100 and len(kept) == len(expected)
    for got, want in zip(kept, expected, strict=True):
        assert want is not None and got.dtype == want.dtype and np.array_equal(got, want)
    assert dropped == Counter(f"dropped test ring: {p}" for p in problems if p is not None)
    assert set(problems) == {None, *RING_PROBLEMS}
