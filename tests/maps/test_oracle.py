"""Signed distance against shapely as an exact oracle, on every real drivable area."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import box
from shapely.geometry.polygon import orient

from ontrack import DrivableArea, RoadEdges, signed_distance
from tests.real_maps import (
    RealArea,
    av2_areas,
    nuscenes_geojson_areas,
    nuscenes_sample_area,
    nuscenes_sample_files,
)

QUERY_RADIUS = 30.0
CLIP_MARGIN = 60.0  # the clipped oracle is exact for points closer than this to the real boundary


def _points_around(targets: np.ndarray, per_target: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    radius = QUERY_RADIUS * np.sqrt(rng.uniform(size=(len(targets), per_target)))
    angle = rng.uniform(-np.pi, np.pi, size=(len(targets), per_target))
    offsets = np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    return (targets[:, None, :] + offsets).reshape(-1, 2)


def _oracle(area: RealArea, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance (shapely) of points near the area's targets; NaN where unknown."""
    result = np.full(len(points), np.nan)
    inside = np.zeros(len(points), dtype=bool)
    half = QUERY_RADIUS + CLIP_MARGIN
    per_target = len(points) // len(area.targets)
    for k, target in enumerate(area.targets):
        chunk = slice(k * per_target, (k + 1) * per_target)
        window = box(target[0] - half, target[1] - half, target[0] + half, target[1] + half)
        clipped = shapely.intersection(area.geometry, window)
        xy = points[chunk]
        distance = shapely.distance(clipped.boundary, shapely.points(xy))
        contained = shapely.contains_xy(clipped, xy[:, 0], xy[:, 1])
        distance = np.where(distance < CLIP_MARGIN, distance, np.nan)
        result[chunk] = np.where(contained, -distance, distance)
        inside[chunk] = contained
    return result, inside


def _all_areas(root: Path) -> list[tuple[RealArea, str]]:
    areas = [(nuscenes_sample_area(p), "rings") for p in nuscenes_sample_files(root)]
    areas += [(a, "shapely") for a in nuscenes_geojson_areas(root)]
    areas += [(a, "shapely") for a in av2_areas(root)]
    return areas


def _build(area: RealArea, how: str, dtype: torch.dtype) -> DrivableArea:
    if how == "rings":
        return DrivableArea.from_rings([area.rings], dtype=dtype)
    return DrivableArea.from_shapely([area.geometry], dtype=dtype)


@pytest.fixture(scope="module")
def oracle_cases(
    sample_data: Path,
) -> list[tuple[RealArea, str, np.ndarray, np.ndarray, np.ndarray]]:
    cases = []
    for i, (area, how) in enumerate(_all_areas(sample_data)):
        per_target = 1500 if how == "rings" else 800
        points = _points_around(area.targets, per_target, seed=i)
        expected, inside = _oracle(area, points)
        cases.append((area, how, points, expected, inside))
    return cases


def test_every_source_is_covered(oracle_cases: list) -> None:
    names = [case[0].name for case in oracle_cases]
    assert sum(n.startswith("sd_nuscenes") for n in names) == 43
    assert {
        "boston_drivable_area",
        "onenorth_drivable_area",
        "holland_village_drivable_area",
    } <= set(names)
    assert (
        len([n for n in names if not n.startswith(("sd_", "boston", "onenorth", "holland"))]) == 4
    )
    total = sum(np.isfinite(case[3]).sum() for case in oracle_cases)
    assert total >= 100_000


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize(("dtype", "tolerance"), [(torch.float64, 1e-4), (torch.float32, 2e-3)])
def test_signed_distance_matches_shapely(
    oracle_cases: list,
    dtype: torch.dtype,
    tolerance: float,
    backend: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", backend)
    worst = 0.0
    sign_errors = 0
    for area, how, points, expected, inside in oracle_cases:
        built = _build(area, how, dtype)
        query = torch.as_tensor(points, dtype=dtype).unsqueeze(0)
        ours = signed_distance(query, built)[0].double().numpy()
        known = np.isfinite(expected)
        error = np.abs(ours[known] - expected[known])
        worst = max(worst, float(error.max()))
        clear = known & (np.abs(expected) > 1e-3)
        sign_errors += int(((ours[clear] < 0) != inside[clear]).sum())
        assert error.max() <= tolerance, f"{area.name}: max error {error.max():.2e} m"
    assert sign_errors == 0
    print(f"{backend}, {dtype}: worst |error| {worst:.2e} m")


def test_road_edges_agree_with_polygon_version(oracle_cases: list) -> None:
    """A polygon's oriented rings given as road edges give the same signed distance."""
    for area, _, points, _, _ in oracle_cases[-7:]:
        polygons = list(getattr(area.geometry, "geoms", [area.geometry]))
        lines = []
        for polygon in polygons:
            polygon = orient(polygon, sign=1.0)
            lines += [np.asarray(r.coords) for r in [polygon.exterior, *polygon.interiors]]
        edges = RoadEdges.from_polylines([lines], dtype=torch.float64)
        polygon_area = DrivableArea.from_shapely([area.geometry], dtype=torch.float64)
        query = torch.as_tensor(points, dtype=torch.float64).unsqueeze(0)
        a = signed_distance(query, edges)
        b = signed_distance(query, polygon_area)
        torch.testing.assert_close(a, b, atol=1e-9, rtol=0)


def test_rings_and_shapely_constructors_agree(oracle_cases: list) -> None:
    """from_rings (orientation by nesting parity) equals from_shapely on the same geometry."""
    area, _, points, _, _ = oracle_cases[0]
    from_rings = DrivableArea.from_rings([area.rings], dtype=torch.float64)
    from_geometry = DrivableArea.from_shapely([area.geometry], dtype=torch.float64)
    query = torch.as_tensor(points, dtype=torch.float64).unsqueeze(0)
    torch.testing.assert_close(
        signed_distance(query, from_rings), signed_distance(query, from_geometry), atol=1e-6, rtol=0
    )


def test_crop_is_exact_near_the_centre(oracle_cases: list) -> None:
    for area, how, points, _, _ in oracle_cases[:10]:
        full = _build(area, how, torch.float64)
        centre = torch.as_tensor(area.targets[:1], dtype=torch.float64)
        radius = 60.0
        cropped = full.crop(centre, radius)
        assert int(cropped.num_edges[0]) < int(full.num_edges[0])
        query = torch.as_tensor(points, dtype=torch.float64).unsqueeze(0)
        exact = signed_distance(query, full)
        near = (query - centre).norm(dim=-1) + exact.abs() <= radius
        torch.testing.assert_close(signed_distance(query, cropped)[near], exact[near])
