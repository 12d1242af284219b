"""The numba and torch backends of the search: exact against brute force, equal to each other."""

from __future__ import annotations

import math
import multiprocessing
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ontrack import Centerlines, DrivableArea, signed_distance
from ontrack.geometry import (
    HeadingTerm,
    _numba_kernels,
    direction_costs,
    nearest_elements,
    resolve_backend,
    signed_distance_to_edges,
)
from ontrack.losses import direction_consistency_loss, offroad_loss
from ontrack.losses.offroad import offroad_terms
from tests.real_maps import load_nuscenes_sample, nuscenes_sample_area, nuscenes_sample_files

BACKENDS = ("numba", "torch")


def _brute_heading_cost(
    points: torch.Tensor,
    heading: torch.Tensor,
    defined: torch.Tensor,
    centres: torch.Tensor,
    yaw: torch.Tensor,
    seg_mask: torch.Tensor,
    dead_zone: float,
    margin: float,
) -> torch.Tensor:
    distance = (points.unsqueeze(2) - centres.unsqueeze(1)).norm(dim=-1)
    gap = torch.remainder(yaw.unsqueeze(1) - heading.unsqueeze(2) + math.pi, 2 * math.pi) - math.pi
    cost = torch.relu(distance - dead_zone) + torch.relu(gap.abs() - margin) * defined.unsqueeze(2)
    return torch.where(seg_mask.unsqueeze(1), cost, torch.inf)


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_points=st.integers(1, 150),
    n_centres=st.integers(1, 400),
    dead_zone=st.floats(0.0, 5.0),
    margin=st.floats(0.0, 3.0),
)
def test_heading_search_equals_brute_force(
    backend: str, seed: int, n_points: int, n_centres: int, dead_zone: float, margin: float
) -> None:
    rng = np.random.default_rng(seed)
    # Trajectory-like points (consecutive neighbours) and scattered ones.
    walk = rng.normal(0, 2.0, (2, n_points, 2)).cumsum(1)
    points = torch.as_tensor(np.where(rng.uniform(size=(2, n_points, 1)) < 0.8, walk, 30 * walk))
    centres = torch.as_tensor(rng.uniform(-40, 40, (2, n_centres, 2)))
    # Unwrapped angles on purpose: both backends must wrap them.
    yaw = torch.as_tensor(rng.uniform(-10, 10, (2, n_centres)))
    heading = torch.as_tensor(rng.uniform(-10, 10, (2, n_points)))
    defined = torch.as_tensor(rng.uniform(size=(2, n_points)) < 0.8)
    point_mask = torch.as_tensor(rng.uniform(size=(2, n_points)) < 0.9)
    seg_mask = torch.as_tensor(rng.uniform(size=(2, n_centres)) < 0.9)
    index, found = nearest_elements(
        points,
        point_mask,
        centres,
        centres,
        seg_mask,
        dead_zone=dead_zone,
        heading=HeadingTerm(heading, defined, yaw, margin),
        backend=backend,  # type: ignore[arg-type]
    )
    cost = _brute_heading_cost(points, heading, defined, centres, yaw, seg_mask, dead_zone, margin)
    assert torch.equal(found, point_mask & seg_mask.any(1, keepdim=True))
    chosen = cost.gather(2, index.unsqueeze(2)).squeeze(2)
    torch.testing.assert_close(chosen[found], cost.min(2).values[found], atol=1e-9, rtol=0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 3), st.integers(1, 300), st.floats(0.1, 300.0))
def test_numba_distance_search_handles_long_and_degenerate_segments(
    seed: int, batch: int, n_segments: int, scale: float
) -> None:
    """Segments much longer than the index's pieces, zero-length ones, far-away points."""
    rng = np.random.default_rng(seed)
    start = torch.as_tensor(rng.uniform(-scale, scale, (batch, n_segments, 2)))
    end = start + torch.as_tensor(rng.normal(0, scale / 3, (batch, n_segments, 2)))
    end[:, ::5] = start[:, ::5]
    points = torch.as_tensor(rng.uniform(-3 * scale, 3 * scale, (batch, 120, 2)))
    point_mask = torch.ones(batch, 120, dtype=torch.bool)
    seg_mask = torch.as_tensor(rng.uniform(size=(batch, n_segments)) < 0.9)
    index, found = nearest_elements(points, point_mask, start, end, seg_mask, backend="numba")
    d = (points.unsqueeze(2) - start.unsqueeze(1), end.unsqueeze(1) - start.unsqueeze(1))
    t = ((d[0] * d[1]).sum(-1) / (d[1] * d[1]).sum(-1).clamp_min(1e-300)).clamp(0, 1)
    brute = (d[0] - t.unsqueeze(-1) * d[1]).norm(dim=-1)
    brute = torch.where(seg_mask.unsqueeze(1), brute, torch.inf)
    chosen = brute.gather(2, index.unsqueeze(2)).squeeze(2)
    assert torch.equal(found, seg_mask.any(1, keepdim=True).expand_as(found))
    torch.testing.assert_close(chosen[found], brute.min(2).values[found], atol=1e-9, rtol=1e-12)


@pytest.fixture(scope="module")
def real_batch(sample_data: Path) -> tuple[DrivableArea, Centerlines, torch.Tensor]:
    """Eight real nuScenes sample areas and random walks around their targets."""
    files = nuscenes_sample_files(sample_data)[:8]
    areas = [nuscenes_sample_area(path) for path in files]
    lanes = []
    for path in files:
        features = load_nuscenes_sample(path)["map_features"]
        lanes.append(
            [
                np.asarray(f["polyline"], dtype=np.float64)[:, :2]
                for f in features.values()
                if f.get("type", "").startswith("LANE")
            ]
            or [np.zeros((1, 2))]
        )
    rng = np.random.default_rng(0)
    walks = rng.normal(0, 1.0, (len(areas), 6, 60, 2)).cumsum(2)
    pred = torch.as_tensor(np.stack([a.targets[0] for a in areas])[:, None, None] + walks)
    area = DrivableArea.from_rings([a.rings for a in areas], dtype=torch.float64)
    return area, Centerlines.from_polylines(lanes, dtype=torch.float64), pred


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_backends_agree_on_real_maps(
    real_batch: tuple[DrivableArea, Centerlines, torch.Tensor],
    dtype: torch.dtype,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    area, lanes, pred = real_batch
    area, lanes, pred = area.to(dtype=dtype), lanes.to(dtype=dtype), pred.to(dtype)
    atol = 1e-9 if dtype == torch.float64 else 2e-3
    results = {}
    for backend in BACKENDS:
        monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", backend)
        points = pred.clone().requires_grad_(True)
        distance = signed_distance(points, area)
        (offroad_loss(points, area, reduction="sum") + distance.sum()).backward()
        steps = pred.clone().requires_grad_(True)
        direction = direction_consistency_loss(steps, lanes, pred[:, 0, 0], reduction="none")
        direction.sum().backward()
        results[backend] = (distance.detach(), points.grad, direction.detach(), steps.grad)
    names = ("signed distance", "its gradient", "direction loss", "its gradient")
    for name, a, b in zip(names, results["numba"], results["torch"], strict=True):
        assert a is not None and b is not None
        torch.testing.assert_close(a, b, atol=atol, rtol=1e-5, msg=name)
    assert bool((results["numba"][0] > 0).any()) and bool((results["numba"][0] < 0).any())


@pytest.mark.parametrize("threads", [2, 3])
def test_threaded_kernels_equal_one_thread_on_real_maps(
    real_batch: tuple[DrivableArea, Centerlines, torch.Tensor], threads: int
) -> None:
    """Scenes shared out in chunks over threads give the one-thread values and gradients.

    Eight scenes over 2 or 3 threads: chunks of one scene, taken in whatever order the threads
    free up, the last thread's share shorter than the others'.
    """

    def losses() -> tuple[torch.Tensor, ...]:
        points = pred.clone().requires_grad_(True)
        offroad = offroad_loss(points, area, reduction="none")
        direction = direction_consistency_loss(points, lanes, pred[:, 0, 0], reduction="none")
        (offroad.sum() + 2.0 * direction.sum()).backward()
        assert points.grad is not None
        return offroad.detach(), direction.detach(), points.grad

    area, lanes, pred = real_batch
    torch_threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        expected = losses()
        torch.set_num_threads(threads)
        for _ in range(3):
            names = ("offroad", "direction", "gradient")
            for name, a, b in zip(names, losses(), expected, strict=True):
                assert torch.equal(a, b), name
    finally:
        torch.set_num_threads(torch_threads)
    assert bool((expected[0] > 0).any()) and bool((expected[1] > 0).any())


def _searched_then_recomputed(
    pred: torch.Tensor, lanes: Centerlines, start: torch.Tensor
) -> torch.Tensor:
    """The direction loss as it was computed before the fused kernel: the compiled search for
    the winner, then its cost recomputed with autograd (written out here, independently)."""
    B, M, T, _ = pred.shape
    start_b = start.view(B, 1, 1, 2).expand(B, M, 1, 2)
    steps = pred - torch.cat([start_b, pred[:, :, :-1]], 2)
    defined = (steps * steps).sum(-1) >= 0.05**2
    heading = torch.where(
        defined,
        torch.atan2(
            torch.where(defined, steps[..., 1], 0.0), torch.where(defined, steps[..., 0], 1.0)
        ),
        0.0,
    )
    flat = pred.reshape(B, M * T, 2)
    mask = torch.ones(B, M * T, dtype=torch.bool)
    term = HeadingTerm(
        heading.detach().reshape(B, -1), defined.reshape(B, -1), lanes.yaw, math.pi / 3
    )
    index, found = nearest_elements(
        flat, mask, lanes.points, lanes.points, lanes.mask, dead_zone=2.0, heading=term,
        backend="numba",
    )  # fmt: skip
    nearest = lanes.points.gather(1, index.unsqueeze(-1).expand(B, M * T, 2))
    distance = (flat - nearest).norm(dim=-1)
    yaw = lanes.yaw.gather(1, index)
    gap = torch.remainder(yaw - heading.reshape(B, -1) + math.pi, 2 * math.pi) - math.pi
    cost = torch.relu(distance - 2.0) + torch.relu(gap.abs() - math.pi / 3) * defined.reshape(B, -1)
    return torch.where(found, cost, 0.0).reshape(B, M, T).sum(-1)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fused_direction_kernel_equals_search_then_recompute(
    real_batch: tuple[DrivableArea, Centerlines, torch.Tensor], dtype: torch.dtype
) -> None:
    _, lanes, pred = real_batch
    lanes, pred = lanes.to(dtype=dtype), pred.to(dtype)
    start = pred[:, 0, 0] - 0.5
    fused_in = pred.clone().requires_grad_(True)
    fused = direction_consistency_loss(fused_in, lanes, start, reduction="none")
    fused.sum().backward()
    reference_in = pred.clone().requires_grad_(True)
    reference = _searched_then_recomputed(reference_in, lanes, start)
    reference.sum().backward()
    atol = 1e-9 if dtype == torch.float64 else 1e-3
    torch.testing.assert_close(fused, reference, atol=atol, rtol=1e-6)
    torch.testing.assert_close(fused_in.grad, reference_in.grad, atol=atol, rtol=1e-6)
    assert float(reference.detach().min()) >= 0 and bool((reference > 0).any())
    assert bool((reference_in.grad != 0).any())


def test_numba_gradient_passes_gradcheck() -> None:
    square = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
    hole = [[4.0, 4.0], [6.0, 4.0], [5.0, 6.0]]
    area = DrivableArea.from_rings([[square, hole]], dtype=torch.float64)
    points = torch.tensor(
        [[[1.0, 2.5], [12.0, 3.0], [5.0, 4.5], [-1.0, -2.0]]], dtype=torch.float64
    )

    def field(p: torch.Tensor) -> torch.Tensor:
        return signed_distance_to_edges(
            p,
            torch.ones(p.shape[:2], dtype=torch.bool),
            area.start,
            area.end,
            area.start_normal,
            area.end_normal,
            area.mask,
            backend="numba",
        ).distance

    assert torch.autograd.gradcheck(field, (points.requires_grad_(True),))


def _child_distance(queue: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    area = DrivableArea.from_rings([[[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]]] * 4)
    points = torch.tensor([[[1.0, 2.0]]] * 4)
    queue.put(signed_distance(points, area, mask=None).tolist())


def test_numba_backend_survives_fork_and_threads() -> None:
    """DataLoader workers fork after the parent used the threaded kernels; threads may race."""
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        area = DrivableArea.from_rings([[[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]]] * 4)
        points = torch.tensor([[[1.0, 2.0]]] * 4)
        expected = signed_distance(points, area).tolist()
        assert expected == [[-1.0]] * 4
        context = multiprocessing.get_context("fork")
        queue = context.Queue()
        child = context.Process(target=_child_distance, args=(queue,))
        child.start()
        child.join(timeout=60)
        assert child.exitcode == 0
        assert queue.get(timeout=5) == expected

        results: list[list[list[float]]] = []

        def work() -> None:
            for _ in range(20):
                results.append(signed_distance(points, area).tolist())

        workers = [threading.Thread(target=work) for _ in range(4)]
        for worker in workers:
            worker.start()
        for worker in workers:
            worker.join()
        assert results == [expected] * 80
    finally:
        torch.set_num_threads(torch_threads)


def test_varying_sizes_do_not_recompile() -> None:
    """Kernels specialise on dtypes only: new batch, point and edge counts reuse them."""
    rng = np.random.default_rng(0)
    for batch, n_points, n_rings in ((1, 10, 1), (3, 100, 2), (7, 33, 5)):
        rings = [[rng.uniform(0, 50, (int(rng.integers(3, 9)), 2)) for _ in range(n_rings)]]
        area = DrivableArea.from_rings(rings * batch)
        signed_distance(torch.as_tensor(rng.uniform(0, 50, (batch, n_points, 2))).float(), area)
        if batch == 1:
            compiled = len(_numba_kernels._signed_distance_scenes.signatures)
    assert len(_numba_kernels._signed_distance_scenes.signatures) == compiled


def test_backend_choice_errors() -> None:
    assert resolve_backend("auto", torch.device("cpu")) == "numba"
    assert resolve_backend("auto", torch.device("cpu"), custom_cost=True) == "torch"
    assert resolve_backend("auto", torch.device("meta")) == "torch"
    with pytest.raises(ValueError, match="backend"):
        resolve_backend("fast", torch.device("cpu"))
    with pytest.raises(ValueError, match="numba"):
        resolve_backend("numba", torch.device("meta"))
    with pytest.raises(ValueError, match="numba"):
        resolve_backend("numba", torch.device("cpu"), custom_cost=True)


def test_fused_offroad_equals_per_point_terms_with_masks(
    real_batch: tuple[DrivableArea, Centerlines, torch.Tensor], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fused numba offroad sums equal the per-point penalties summed, on both backends."""
    area, _, pred = real_batch
    rng = np.random.default_rng(3)
    valid = torch.as_tensor(rng.uniform(size=pred.shape[:3]) < 0.8)
    valid[0, 1] = False  # a fully masked mode
    values, grads = [], []
    for backend in BACKENDS:
        monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", backend)
        points = pred.clone().requires_grad_(True)
        loss = offroad_loss(points, area, margin=0.5, valid=valid, reduction="none")
        loss.sum().backward()
        terms = offroad_terms(pred, area, margin=0.5, valid=valid)
        torch.testing.assert_close(loss.detach(), terms.penalty.sum(-1), atol=1e-9, rtol=1e-9)
        values.append(loss.detach())
        grads.append(points.grad)
    assert float(values[0][0, 1]) == 0.0 and bool((values[0] > 0).any())
    torch.testing.assert_close(values[0], values[1], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(grads[0], grads[1], atol=1e-9, rtol=1e-9)


@pytest.mark.parametrize("with_start", [True, False])
def test_fused_direction_sums_equal_the_per_point_terms(
    real_batch: tuple[DrivableArea, Centerlines, torch.Tensor], with_start: bool
) -> None:
    # The loss runs headings, search, hinges and the sum over time in one compiled pass; the
    # metrics' per-point terms (direction_terms, headings through autograd) must agree with it,
    # also with masked points, stopped stretches and without a start position.
    from ontrack.losses.direction import direction_terms

    _, lanes, pred = real_batch
    pred = pred.clone()
    pred[:, 1, 20:35] = pred[:, 1, 20:21]  # a stop: no heading there
    valid = torch.rand(pred.shape[:3], generator=torch.Generator().manual_seed(3)) > 0.15
    start = pred[:, 0, 0] - 0.7 if with_start else None
    fused_in = pred.clone().requires_grad_(True)
    fused = direction_consistency_loss(fused_in, lanes, start, valid=valid)
    fused.sum().backward()
    terms_in = pred.clone().requires_grad_(True)
    terms = direction_terms(terms_in, lanes, start, valid=valid)
    per_mode = torch.where(terms.valid.any(-1), terms.cost.sum(-1), 0.0)
    per_mode.sum().backward()
    torch.testing.assert_close(fused, per_mode, atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(fused_in.grad, terms_in.grad, atol=1e-9, rtol=1e-9)
    assert bool((per_mode > 0).any()) and bool((terms_in.grad != 0).any())


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_points=st.integers(1, 150),
    n_centres=st.integers(1, 400),
    spread=st.floats(1.0, 400.0),
    dead_zone=st.floats(0.0, 5.0),
    margin=st.floats(0.0, 3.0),
)
def test_fused_direction_costs_equal_brute_force(
    seed: int,
    n_points: int,
    n_centres: int,
    spread: float,
    dead_zone: float,
    margin: float,
) -> None:
    """The point-grid search of the fused direction kernel: the brute-force minimum per point,
    for points inside and far outside the centres' extent, sparse and dense centres."""
    rng = np.random.default_rng(seed)
    walk = rng.normal(0, 2.0, (2, n_points, 2)).cumsum(1)
    points = torch.as_tensor(np.where(rng.uniform(size=(2, n_points, 1)) < 0.8, walk, 30 * walk))
    centres = torch.as_tensor(rng.uniform(-spread, spread, (2, n_centres, 2)))
    yaw = torch.as_tensor(rng.uniform(-10, 10, (2, n_centres)))
    heading = torch.as_tensor(rng.uniform(-10, 10, (2, n_points)))
    defined = torch.as_tensor(rng.uniform(size=(2, n_points)) < 0.8)
    point_mask = torch.as_tensor(rng.uniform(size=(2, n_points)) < 0.9)
    seg_mask = torch.as_tensor(rng.uniform(size=(2, n_centres)) < 0.9)
    cost, found, index = direction_costs(
        points,
        heading,
        defined,
        point_mask,
        centres,
        yaw,
        seg_mask,
        dead_zone=dead_zone,
        margin=margin,
        backend="numba",
    )
    brute = _brute_heading_cost(points, heading, defined, centres, yaw, seg_mask, dead_zone, margin)
    assert torch.equal(found, point_mask & seg_mask.any(1, keepdim=True))
    best = brute.min(2).values
    torch.testing.assert_close(cost[found], best[found], atol=1e-9, rtol=0)
    chosen = brute.gather(2, index.unsqueeze(2)).squeeze(2)
    torch.testing.assert_close(chosen[found], best[found], atol=1e-9, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_reachable_centreline_points_equal_the_segment_filter(
    real_batch: tuple[DrivableArea, Centerlines, torch.Tensor], dtype: torch.dtype
) -> None:
    # The direction search lists its reachable centreline points in two passes of its own; the
    # list must be the segment search's filter (centreline points as zero-length segments, the
    # heading model), so that the grid and every result stay those of that filter.
    _, lanes, pred = real_batch
    B = pred.shape[0]
    points = pred.reshape(B, -1, 2).to(dtype).numpy()
    elements = lanes.points.to(dtype).numpy()
    element_valid = lanes.mask.numpy()
    rng = np.random.default_rng(5)
    dropped = 0
    for b in range(B):
        for keep in (0.9, 0.05):
            point_valid = rng.uniform(size=points.shape[1]) < keep
            for dead_zone, margin in ((2.0, math.pi / 3), (0.0, 0.0), (5.0, 3.0)):
                ids = _numba_kernels._reachable_points(
                    points[b], point_valid, elements[b], element_valid[b], dead_zone, margin
                )
                mask = _numba_kernels._reachable(
                    points[b],
                    point_valid,
                    elements[b],
                    elements[b],
                    element_valid[b],
                    True,
                    dead_zone,
                    margin,
                )
                np.testing.assert_array_equal(ids, np.flatnonzero(mask))
                dropped += int(element_valid[b].sum()) - len(ids)
    assert dropped > 0  # the filter does drop points on these maps
    # No valid point: nothing to search, nothing listed.
    none = _numba_kernels._reachable_points(
        points[0], np.zeros(points.shape[1], bool), elements[0], element_valid[0], 2.0, 1.0
    )
    assert none.shape == (0,)
