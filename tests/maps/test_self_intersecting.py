"""Self-intersecting rings are filled even-odd, checked against hand-computed points and an
independent crossing-number count written here (no ontrack code in the oracle)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ontrack.maps.boundary import DrivableArea
from ontrack.maps.queries import signed_distance
from ontrack.maps.rings import even_odd_fill

#: A bow-tie whose lobes differ: left lobe (0,0)-(0,4)-(4/3,4/3), right lobe
#: (2,0)-(2,2)-(4/3,4/3); they meet at the crossing (4/3, 4/3).
BOW_TIE = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 4.0]])


def _crossing_parity(points: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd inside test by counting crossings of a ray towards +x (the textbook rule)."""
    a, b = ring, np.roll(ring, -1, axis=0)
    inside = np.zeros(len(points), dtype=bool)
    for (x1, y1), (x2, y2) in zip(a, b, strict=True):
        straddles = (y1 > points[:, 1]) != (y2 > points[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = x1 + (points[:, 1] - y1) * (x2 - x1) / (y2 - y1)
        inside ^= straddles & (points[:, 0] < x_cross)
    return inside


def _sd(ring: np.ndarray, points: np.ndarray) -> np.ndarray:
    area = DrivableArea.from_rings([[ring]], dtype=torch.float64)
    query = torch.as_tensor(points, dtype=torch.float64)[None]
    return signed_distance(query, area)[0].numpy()


def test_both_lobes_of_a_bow_tie_are_inside() -> None:
    points = np.array([[0.2, 1.0], [1.8, 1.0], [0.3, 3.0], [1.5, 0.3], [5.0, 5.0], [1.0, -0.5]])
    sd = _sd(BOW_TIE, points)
    # by hand: the nearest edges are x = 0 (0.2 m), x = 2 (0.2 m), the line 2x + y = 4 of the
    # left lobe (0.4 / sqrt 5); outside: the line 2x + y = 4 of the right lobe (0.7 / sqrt 5),
    # the vertex (2, 2) (3 sqrt 2) and the line y = x (1.5 / sqrt 2)
    expected = [-0.2, -0.2, -0.4 / 5**0.5, 0.7 / 5**0.5, 3 * 2**0.5, 1.5 / 2**0.5]
    np.testing.assert_allclose(sd, expected, atol=1e-9)


def test_a_symmetric_bow_tie_is_not_refused_as_zero_area() -> None:
    # signed area 0 (the lobes cancel), even-odd area 2: both unit-square halves are inside
    ring = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]])
    sd = _sd(ring, np.array([[0.2, 1.0], [1.8, 1.0], [1.0, 0.2], [1.0, 1.8]]))
    assert (sd[:2] < 0).all() and (sd[2:] > 0).all()
    assert even_odd_fill(ring).area == pytest.approx(2.0)


def test_a_pentagram_has_an_empty_centre() -> None:
    k = np.arange(5)
    star = np.stack(
        [np.cos(np.pi / 2 + 4 * np.pi * k / 5), np.sin(np.pi / 2 + 4 * np.pi * k / 5)], 1
    )
    sd = _sd(star, np.array([[0.0, 0.0], [0.0, 0.8], [0.0, -1.5]]))
    assert sd[0] > 0 and sd[1] < 0 and sd[2] > 0  # centre (wound twice) out, a tip in


def test_random_self_intersecting_rings_match_the_crossing_count() -> None:
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        ring = rng.uniform(-10, 10, size=(int(rng.integers(4, 10)), 2))
        points = rng.uniform(-12, 12, size=(400, 2))
        sd = _sd(ring, points)
        clear = np.abs(sd) > 1e-6  # the sign of points on the boundary is 0 by contract
        np.testing.assert_array_equal(sd[clear] < 0, _crossing_parity(points, ring)[clear])
        checked += int(clear.sum())
    assert checked > 15000
