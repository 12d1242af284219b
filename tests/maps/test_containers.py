"""Map containers: construction, orientation, masks, transforms, crop and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ontrack import Centerlines, DrivableArea, RoadEdges, nearest_centerline_point, signed_distance

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
HOLE = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
PROBES = torch.tensor([[[5.0, 5.0], [2.0, 5.0], [12.0, 5.0], [5.0, 4.5]]], dtype=torch.float64)
EXPECTED = [1.0, -2.0, 2.0, 0.5]  # in the hole, on the road, outside, in the hole near its edge


@pytest.mark.parametrize("flip_exterior", [False, True])
@pytest.mark.parametrize("flip_hole", [False, True])
@pytest.mark.parametrize("close_rings", [False, True])
def test_orientation_and_closing_do_not_matter(
    flip_exterior: bool, flip_hole: bool, close_rings: bool
) -> None:
    exterior = SQUARE[::-1] if flip_exterior else SQUARE
    hole = HOLE[::-1] if flip_hole else HOLE
    if close_rings:
        exterior = np.vstack([exterior, exterior[:1]])
        hole = np.vstack([hole, hole[:1]])
    area = DrivableArea.from_rings([[exterior, hole]], dtype=torch.float64)
    assert signed_distance(PROBES, area)[0].tolist() == pytest.approx(EXPECTED)


def test_nested_rings_fill_even_odd() -> None:
    island = np.array([[4.5, 4.5], [5.5, 4.5], [5.5, 5.5], [4.5, 5.5]])  # road inside the hole
    area = DrivableArea.from_rings([[SQUARE, HOLE, island]], dtype=torch.float64)
    points = torch.tensor([[[5.0, 5.0], [4.2, 5.0], [2.0, 2.0]]], dtype=torch.float64)
    assert signed_distance(points, area)[0].tolist() == pytest.approx([-0.5, 0.2, -2.0])


def test_padding_and_batch_independence() -> None:
    big = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]])
    batched = DrivableArea.from_rings([[SQUARE, HOLE], [big]], dtype=torch.float64)
    alone = DrivableArea.from_rings([[SQUARE, HOLE]], dtype=torch.float64)
    assert batched.mask.sum(1).tolist() == [8, 4]
    points = torch.cat([PROBES, PROBES])
    torch.testing.assert_close(signed_distance(points, batched)[:1], signed_distance(PROBES, alone))
    assert signed_distance(points, batched)[1].tolist() == pytest.approx([-5.0, -2.0, -5.0, -4.5])


def test_zero_length_edges_are_removed() -> None:
    repeated = np.array(
        [[0.0, 0.0], [0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [10.0, 10.0], [0.0, 10.0]]
    )
    area = DrivableArea.from_rings([[repeated]], dtype=torch.float64)
    assert int(area.num_edges[0]) == 4
    probe = torch.tensor([[[-1.0, -1.0], [5.0, 5.0]]], dtype=torch.float64, requires_grad=True)
    distance = signed_distance(probe, area)
    distance.sum().backward()
    assert distance[0].tolist() == pytest.approx([math.sqrt(2), -5.0])
    assert torch.isfinite(probe.grad).all()


def test_point_on_boundary_and_vertex() -> None:
    area = DrivableArea.from_rings([[SQUARE]], dtype=torch.float64)
    probe = torch.tensor([[[10.0, 5.0], [10.0, 10.0]]], dtype=torch.float64, requires_grad=True)
    distance = signed_distance(probe, area)
    distance.sum().backward()
    assert distance[0].tolist() == [0.0, 0.0]
    assert torch.isfinite(probe.grad).all()
    torch.testing.assert_close(probe.grad[0, 0], torch.tensor([1.0, 0.0], dtype=torch.float64))


def test_transform_and_agent_frame_preserve_distances() -> None:
    area = DrivableArea.from_rings([[SQUARE, HOLE]], dtype=torch.float64)
    origin = torch.tensor([[3.0, 7.0]], dtype=torch.float64)
    yaw = torch.tensor([0.7], dtype=torch.float64)
    local = area.to_agent_frame(origin, yaw)
    c, s = math.cos(0.7), math.sin(0.7)
    rotation = torch.tensor([[c, s], [-s, c]], dtype=torch.float64)
    moved = (PROBES - origin) @ rotation.T
    torch.testing.assert_close(signed_distance(moved, local), signed_distance(PROBES, area))
    with pytest.raises(ValueError, match="proper rotations"):
        area.transform(torch.tensor([[[1.0, 0.0], [0.0, -1.0]]]), torch.zeros(1, 2))


def test_to_dtype_and_select() -> None:
    area = DrivableArea.from_rings([[SQUARE], [HOLE]])
    assert area.dtype == torch.float32
    doubled = area.to(dtype=torch.float64)
    assert doubled.start.dtype == torch.float64 and doubled.mask.dtype == torch.bool
    assert doubled[1].batch_size == 1
    assert int(doubled[1].num_edges[0]) == 4


def test_open_road_edges_sign_beyond_the_ends() -> None:
    # a straight kerb along +x: road on its left (y > 0)
    edges = RoadEdges.from_polylines(
        [[np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])]], dtype=torch.float64
    )
    points = torch.tensor(
        [[[5.0, 2.0], [15.0, -3.0], [25.0, 1.0], [-4.0, -3.0]]], dtype=torch.float64
    )
    assert signed_distance(points, edges)[0].tolist() == pytest.approx(
        [-2.0, 3.0, -math.sqrt(26), 5.0]
    )


def test_centerline_yaw_derivation_and_nearest_point() -> None:
    lane = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
    lines = Centerlines.from_polylines([[lane]], dtype=torch.float64)
    assert lines.yaw[0].tolist() == pytest.approx(
        [0.0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2]
    )
    given = Centerlines.from_polylines([[np.array([[0.0, 0.0, 3 * math.pi], [5.0, 0.0, 0.0]])]])
    assert given.yaw[0, 0].item() == pytest.approx(math.pi, abs=1e-6)
    query = torch.tensor([[[0.5, -2.0], [3.0, 1.5]]], dtype=torch.float64, requires_grad=True)
    nearest = nearest_centerline_point(query, lines)
    assert nearest.distance[0].tolist() == pytest.approx([2.0, 2.0])
    torch.testing.assert_close(
        nearest.point[0], torch.tensor([[0.5, 0.0], [1.0, 1.5]], dtype=torch.float64)
    )
    assert nearest.yaw[0, 1].item() == pytest.approx(math.pi / 2)
    nearest.distance.sum().backward()
    assert torch.isfinite(query.grad).all()


def test_centerline_crop_and_transform() -> None:
    xs = np.arange(0.0, 100.0)
    lines = Centerlines.from_polylines(
        [[np.stack([xs, np.zeros_like(xs)], 1)]], dtype=torch.float64
    )
    cropped = lines.crop(torch.tensor([[50.0, 0.0]]), 10.0)
    assert int(cropped.mask.sum()) == 21
    turned = lines.transform(
        torch.tensor([[[0.0, -1.0], [1.0, 0.0]]], dtype=torch.float64), torch.zeros(1, 2)
    )
    assert turned.yaw[0, 0].item() == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("rings", "match"),
    [
        (
            [[np.array([[0.0, 0.0], [1.0, 1.0]])]],
            r"rings\[0\]\[0\]: expected at least 3 distinct points",
        ),
        (
            [[np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])]],
            r"rings\[0\]\[0\]: expected at least 3",
        ),
        (
            [[SQUARE], [np.array([[0.0, np.nan], [1.0, 0.0], [1.0, 1.0]])]],
            r"rings\[1\]\[0\]: contains NaN",
        ),
        ([[np.zeros((4, 1))]], r"rings\[0\]\[0\]: expected shape \(N, 2\)"),
        (
            [[np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])]],
            r"rings\[0\]\[0\]: ring has zero area",
        ),
        (np.zeros((1, 4, 2)), "rings: expected a list over the batch"),
    ],
)
def test_bad_rings_raise(rings: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DrivableArea.from_rings(rings)  # type: ignore[arg-type]


def test_bad_queries_raise() -> None:
    area = DrivableArea.from_rings([[SQUARE]])
    with pytest.raises(ValueError, match="points: batch size 2"):
        signed_distance(torch.zeros(2, 3, 2), area)
    with pytest.raises(ValueError, match="center: expected shape"):
        area.crop(torch.zeros(2, 2), 5.0)
    with pytest.raises(ValueError, match="radius"):
        area.crop(torch.zeros(1, 2), 0.0)
    with pytest.raises(ValueError, match=r"polylines\[0\]\[0\]: a polyline without yaw"):
        Centerlines.from_polylines([[np.array([[1.0, 1.0], [1.0, 1.0]])]])


def test_edge_arrays_round_trip() -> None:
    area = DrivableArea.from_rings([[SQUARE, HOLE], [SQUARE]], dtype=torch.float64)
    arrays = [area.edge_arrays(0), area.edge_arrays(1)]
    assert arrays[0].shape == (8, 4, 2)
    again = DrivableArea.from_edge_arrays(arrays, dtype=torch.float64)
    points = torch.cat([PROBES, PROBES])
    torch.testing.assert_close(signed_distance(points, again), signed_distance(points, area))
    empty = DrivableArea.from_edge_arrays([np.zeros((0, 4, 2))])
    assert not bool(empty.has_edges[0])
    with pytest.raises(ValueError, match=r"arrays\[0\]: expected shape"):
        DrivableArea.from_edge_arrays([np.zeros((3, 2))])
