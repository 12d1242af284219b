"""Property tests: random polygons with holes against shapely; search against brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from ontrack import DrivableArea, signed_distance
from ontrack.geometry import even_odd_contains, nearest_elements, squared_distance_to_segments


def _star(rng: np.random.Generator, centre: np.ndarray, radius: float, n: int) -> np.ndarray:
    angles = np.sort(rng.uniform(0, 2 * math.pi, n))
    radii = radius * rng.uniform(0.4, 1.0, n)
    return centre + np.stack([radii * np.cos(angles), radii * np.sin(angles)], 1)


@st.composite
def polygons_with_holes(draw: st.DrawFn) -> tuple[list[np.ndarray], Polygon]:
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    exterior = _star(rng, np.zeros(2), 50.0, draw(st.integers(3, 40)))
    if draw(st.booleans()):
        exterior = exterior[::-1]  # orientation must not matter
    holes = []
    for _ in range(draw(st.integers(0, 3))):
        centre = rng.uniform(-20, 20, 2)
        hole = _star(rng, centre, rng.uniform(2, 8), int(rng.integers(3, 12)))
        holes.append(hole if rng.uniform() < 0.5 else hole[::-1])
    polygon = Polygon(exterior, holes)
    assume(polygon.is_valid)
    return [exterior, *holes], polygon


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(polygons_with_holes(), st.integers(0, 1000))
def test_random_polygons_with_holes_match_shapely(case: tuple, seed: int) -> None:
    rings, polygon = case
    area = DrivableArea.from_rings([rings], dtype=torch.float64)
    points = np.random.default_rng(seed).uniform(-70, 70, (400, 2))
    ours = signed_distance(torch.as_tensor(points).unsqueeze(0), area)[0].numpy()
    distance = shapely.distance(polygon.boundary, shapely.points(points))
    inside = shapely.contains_xy(polygon, points[:, 0], points[:, 1])
    expected = np.where(inside, -distance, distance)
    np.testing.assert_allclose(ours, expected, atol=1e-9)


@pytest.mark.parametrize("backend", ["numba", "torch"])
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 3), st.integers(1, 200), st.integers(1, 300))
def test_search_equals_brute_force(
    backend: str, seed: int, batch: int, n_points: int, n_segments: int
) -> None:
    rng = np.random.default_rng(seed)
    points = torch.as_tensor(rng.uniform(-100, 100, (batch, n_points, 2)))
    start = torch.as_tensor(rng.uniform(-100, 100, (batch, n_segments, 2)))
    end = start + torch.as_tensor(rng.normal(0, 5, (batch, n_segments, 2)))
    end[:, ::7] = start[:, ::7]  # some zero-length segments
    point_mask = torch.as_tensor(rng.uniform(size=(batch, n_points)) < 0.9)
    seg_mask = torch.as_tensor(rng.uniform(size=(batch, n_segments)) < 0.8)
    index, found = nearest_elements(
        points,
        point_mask,
        start,
        end,
        seg_mask,
        budget=4096,
        backend=backend,  # type: ignore[arg-type]
    )
    brute = squared_distance_to_segments(points.unsqueeze(2), start.unsqueeze(1), end.unsqueeze(1))
    brute = torch.where(seg_mask.unsqueeze(1), brute, torch.inf)
    best = brute.min(2).values
    expected_found = point_mask & seg_mask.any(1, keepdim=True)
    assert torch.equal(found, expected_found)
    chosen = brute.gather(2, index.unsqueeze(2)).squeeze(2)
    torch.testing.assert_close(chosen[found], best[found])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 5.0), st.floats(0.0, 3.0))
def test_search_with_bounded_cost_equals_brute_force(
    seed: int, dead_zone: float, slack: float
) -> None:
    """A cost in [f(d), f(d) + slack] with f(d) = max(d - dead_zone, 0) is minimised exactly."""
    rng = np.random.default_rng(seed)
    points = torch.as_tensor(rng.uniform(-50, 50, (2, 150, 2)))
    centres = torch.as_tensor(rng.uniform(-50, 50, (2, 400, 2)))
    extra = torch.as_tensor(rng.uniform(0, slack, (2, 150, 400)))
    mask_p = torch.ones(2, 150, dtype=torch.bool)
    mask_s = torch.ones(2, 400, dtype=torch.bool)

    def cost(
        dist_sq: torch.Tensor, point_flat: torch.Tensor, seg_flat: torch.Tensor
    ) -> torch.Tensor:
        b = point_flat // 150
        return torch.relu(dist_sq.sqrt() - dead_zone) + extra[b, point_flat % 150, seg_flat % 400]

    index, found = nearest_elements(
        points, mask_p, centres, centres, mask_s, dead_zone=dead_zone, slack=slack, pair_cost=cost
    )
    full = torch.relu((points.unsqueeze(2) - centres.unsqueeze(1)).norm(dim=-1) - dead_zone) + extra
    chosen = full.gather(2, index.unsqueeze(2)).squeeze(2)
    assert bool(found.all())
    torch.testing.assert_close(chosen, full.min(2).values)


def test_even_odd_contains_handles_holes_and_vertices() -> None:
    square = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], dtype=float)
    hole = np.array([[1, 1], [3, 1], [3, 3], [1, 3]], dtype=float)
    starts = torch.as_tensor(np.concatenate([square, hole]))
    ends = torch.as_tensor(np.concatenate([np.roll(square, -1, 0), np.roll(hole, -1, 0)]))
    # (0.5, 1.0) casts its ray exactly through the hole's vertex (1, 1) and (3, 1).
    points = torch.tensor([[0.5, 0.5], [2.0, 2.0], [5.0, 2.0], [0.5, 1.0], [0.5, 3.5]])
    assert even_odd_contains(points, starts, ends).tolist() == [True, False, False, True, True]
