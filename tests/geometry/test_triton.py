"""The triton backend against the numba and torch backends, in Triton's interpreter on CPU.

Without a GPU the kernels run in Triton's interpreter (``TRITON_INTERPRET=1``, set here before
the kernels are first imported) on CPU tensors, so CI checks the GPU code path on every real
drivable area of the oracle test. With CUDA the same tests run the compiled kernels on the GPU
(the references then run on CPU copies). Sizes are small: the interpreter runs every tile as a
handful of numpy calls.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

if importlib.util.find_spec("triton") is None:
    pytest.skip(
        'triton is not installed (pip install "ontrack[gpu]"): the triton backend is untested',
        allow_module_level=True,
    )

CUDA = torch.cuda.is_available()
if not CUDA:
    # Read by Triton at its first import (tests/conftest.py sets it before any collection).
    os.environ.setdefault("TRITON_INTERPRET", "1")
DEVICE = torch.device("cuda" if CUDA else "cpu")

import ontrack  # noqa: E402
from ontrack import Centerlines, DrivableArea, signed_distance  # noqa: E402
from ontrack.bench.loss_cases import build_cases, load_nuscenes_samples  # noqa: E402
from ontrack.geometry import (  # noqa: E402
    HeadingTerm,
    _triton_kernels,
    nearest_elements,
    resolve_backend,
    signed_distance_to_edges,
)
from ontrack.losses import direction_consistency_loss, offroad_loss  # noqa: E402
from tests.real_maps import (  # noqa: E402
    av2_areas,
    nuscenes_geojson_areas,
    nuscenes_sample_files,
    nuscenes_sample_rings,
)

#: Agreement asked of the triton backend (absolute, values and gradients).
TOLERANCE = {torch.float32: 1e-5, torch.float64: 1e-9}
REFERENCES = ("numba", "torch")
POINTS_PER_AREA = 12


@pytest.fixture(scope="module")
def real_areas(sample_data: Path) -> list[tuple[str, DrivableArea, np.ndarray]]:
    """Every real drivable area of the oracle test (float64) with a few query points."""
    return _areas(sample_data, torch.float64)


def _areas(root: Path, dtype: torch.dtype) -> list[tuple[str, DrivableArea, np.ndarray]]:
    """Every real drivable area of the oracle test with a few query points around its targets."""
    rng = np.random.default_rng(0)
    found = []
    for path in nuscenes_sample_files(root):
        rings, targets = nuscenes_sample_rings(path)
        found.append((path.stem, DrivableArea.from_rings([rings], dtype=dtype), targets))
    for area in [*nuscenes_geojson_areas(root), *av2_areas(root)]:
        found.append(
            (area.name, DrivableArea.from_shapely([area.geometry], dtype=dtype), area.targets)
        )
    cases = []
    for name, built, targets in found:
        chosen = targets[rng.integers(0, len(targets), POINTS_PER_AREA)]
        points = chosen + rng.normal(0.0, 15.0, chosen.shape)
        cases.append((name, built, points))
    return cases


def _run(backend: str, fn: Callable[[torch.Tensor], torch.Tensor], pred: torch.Tensor) -> tuple:
    """``fn(pred)`` and its gradient w.r.t. ``pred`` (summed output) on ``backend``."""
    device = DEVICE if backend == "triton" else torch.device("cpu")
    leaf = pred.detach().to(device).requires_grad_(True)
    previous = os.environ.get("ONTRACK_SEARCH_BACKEND")
    os.environ["ONTRACK_SEARCH_BACKEND"] = backend
    try:
        out = fn(leaf)
        (grad,) = torch.autograd.grad(out.sum(), leaf, allow_unused=True)
    finally:
        if previous is None:
            del os.environ["ONTRACK_SEARCH_BACKEND"]
        else:
            os.environ["ONTRACK_SEARCH_BACKEND"] = previous
    grad = torch.zeros_like(leaf) if grad is None else grad
    return out.detach().cpu().double(), grad.cpu().double()


@pytest.fixture(scope="module")
def loss_cases(sample_data: Path) -> list:
    """Real nuScenes batches: 200 m boxes and whole maps, 2 modes of 12 steps (+ masks)."""
    scenes = load_nuscenes_samples(sample_data)
    cases = build_cases(scenes, 3)
    return [
        (c.name, c.pred[:, :2, :12].contiguous(), c.area, c.centerlines, c.start) for c in cases
    ]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_signed_distance_agrees_on_every_real_area(
    real_areas: list, dtype: torch.dtype, capsys: pytest.CaptureFixture[str]
) -> None:
    """Values and gradients to 1e-5 (float32) / 1e-9 (float64) against numba and torch."""
    tolerance = TOLERANCE[dtype]
    worst = {name: [0.0, 0.0] for name in REFERENCES}
    differing = 0
    total = 0
    for name, area64, points in real_areas:
        area = area64.to(dtype=dtype)
        query = torch.as_tensor(points, dtype=dtype).unsqueeze(0)
        mask = torch.ones(query.shape[:2], dtype=torch.bool)
        mask[0, ::5] = False  # masked points: 0, not valid, no gradient

        def distance(
            p: torch.Tensor, area: DrivableArea = area, mask: torch.Tensor = mask
        ) -> torch.Tensor:
            moved = area.to(device=p.device)
            return signed_distance(p, moved, mask=mask.to(p.device))

        value, grad = _run("triton", distance, query)
        assert torch.all(value[~mask] == 0) and torch.all(grad[~mask] == 0)
        for reference in REFERENCES:
            ref_value, ref_grad = _run(reference, distance, query)
            value_error = (value - ref_value).abs().max().item()
            # A float32 search may pick the other edge of a near-tie (same distance to 1e-5);
            # the gradient is compared where both pick an edge with the same distance
            # derivative, i.e. everywhere but those ties.
            same = (grad - ref_grad).norm(dim=-1) <= tolerance
            differing += int((~same).sum())
            grad_error = (grad - ref_grad).norm(dim=-1)[same].max().item()
            assert value_error <= tolerance, f"{name} vs {reference}: value {value_error:.1e}"
            worst[reference][0] = max(worst[reference][0], value_error)
            worst[reference][1] = max(worst[reference][1], grad_error)
            total += int(mask.sum())
    # Near-ties are rare on real maps: at most 1 point in 200 (none in float64).
    assert differing <= (0 if dtype == torch.float64 else total // 200), differing
    with capsys.disabled():
        for reference, (v, g) in worst.items():
            print(
                f"\ntriton vs {reference}, {dtype}: worst |value| {v:.1e} m, "
                f"worst |gradient| {g:.1e}, gradient ties {differing}/{total}"
            )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_losses_agree_on_real_batches(
    loss_cases: list, dtype: torch.dtype, capsys: pytest.CaptureFixture[str]
) -> None:
    """Offroad (fused hinge sums) and direction (fused minimum) per mode, values and gradients."""
    tolerance = TOLERANCE[dtype]
    lines = []
    for name, pred, area, centerlines, start in loss_cases:
        pred = pred.to(dtype)
        area = area.to(dtype=dtype)
        centerlines = centerlines.to(dtype=dtype)
        start = start.to(dtype)
        valid = torch.ones(pred.shape[:3], dtype=torch.bool)
        valid[0, 1] = False  # a whole mode
        valid[1, :, 7:] = False  # trailing steps

        def offroad(
            p: torch.Tensor, area: DrivableArea = area, valid: torch.Tensor = valid
        ) -> torch.Tensor:
            return offroad_loss(p, area.to(device=p.device), valid=valid.to(p.device))

        def direction(
            p: torch.Tensor,
            lanes: Centerlines = centerlines,
            start: torch.Tensor = start,
            valid: torch.Tensor = valid,
        ) -> torch.Tensor:
            return direction_consistency_loss(
                p, lanes.to(device=p.device), start.to(p.device), valid=valid.to(p.device)
            )

        for loss_name, fn in (("offroad", offroad), ("direction", direction)):
            value, grad = _run("triton", fn, pred)
            assert grad[~valid].abs().max() == 0
            for reference in REFERENCES:
                ref_value, ref_grad = _run(reference, fn, pred)
                value_error = (value - ref_value).abs().max().item()
                grad_error = (grad - ref_grad).abs().max().item()
                label = f"{name}, {loss_name} vs {reference}"
                assert value_error <= tolerance * pred.shape[2], f"{label}: value {value_error}"
                assert grad_error <= tolerance, f"{label}: gradient {grad_error:.1e}"
                lines.append(f"{label}: |value| {value_error:.1e}, |gradient| {grad_error:.1e}")
    with capsys.disabled():
        print("", *(f"{dtype}, {line}" for line in lines), sep="\n")


def test_search_index_is_a_true_minimiser(loss_cases: list) -> None:
    """Both cost models of nearest_elements: the triton winner's cost is the numba minimum."""
    _, pred, _, centerlines, _ = loss_cases[0]
    B, M, T, _ = pred.shape
    points = pred.reshape(B, M * T, 2).double()
    mask = torch.ones(B, M * T, dtype=torch.bool)
    lanes = centerlines.to(dtype=torch.float64)
    heading = HeadingTerm(
        torch.linspace(-3.0, 3.0, M * T, dtype=torch.float64).expand(B, -1),
        torch.arange(M * T).expand(B, -1) % 3 != 0,
        lanes.yaw,
        0.3,
    )
    moved = lanes.to(device=DEVICE)
    on_device = HeadingTerm(
        heading.point_heading.to(DEVICE), heading.point_defined.to(DEVICE), moved.yaw, 0.3
    )
    for extra, device_extra in (
        ({}, {}),
        ({"heading": heading, "dead_zone": 1.0}, {"heading": on_device, "dead_zone": 1.0}),
    ):
        ours, ours_found = (
            t.cpu()
            for t in nearest_elements(
                points.to(DEVICE),
                mask.to(DEVICE),
                moved.points,
                moved.points,
                moved.mask,
                backend="triton",
                **device_extra,
            )
        )
        ref, ref_found = nearest_elements(
            points, mask, lanes.points, lanes.points, lanes.mask, backend="numba", **extra
        )
        assert torch.equal(ours_found, ref_found)

        def cost(index: torch.Tensor, extra: dict = extra) -> torch.Tensor:
            chosen = lanes.points.gather(1, index.unsqueeze(-1).expand(-1, -1, 2))
            distance = (points - chosen).norm(dim=-1)
            if not extra:
                return distance
            yaw = lanes.yaw.gather(1, index)
            gap = torch.remainder(yaw - heading.point_heading + np.pi, 2 * np.pi) - np.pi
            hinge = torch.relu(gap.abs() - heading.margin) * heading.point_defined
            return torch.relu(distance - 1.0) + hinge

        torch.testing.assert_close(cost(ours), cost(ref), rtol=0, atol=1e-9)


def test_other_block_sizes_give_the_same_answer(loss_cases: list) -> None:
    """In the interpreter: the GPU's tile sizes (several edge tiles per scene); on a GPU: the
    interpreter's. The kernels are the same code, only the block constants differ."""
    _, pred, area, _, _ = loss_cases[0]
    flat = pred[:, :1].reshape(pred.shape[0], -1, 2).double().to(DEVICE)
    area = area.to(device=DEVICE, dtype=torch.float64)
    mask = torch.ones(flat.shape[:2], dtype=torch.bool, device=DEVICE)
    args = (flat, mask, area.start, area.end, area.start_normal, area.end_normal, area.mask)
    wide = signed_distance_to_edges(*args, backend="triton")
    k = _triton_kernels
    patch = pytest.MonkeyPatch()
    with patch.context() as m:
        if CUDA:
            m.setattr(k, "BLOCK_POINTS", k.INTERPRETED_BLOCK_POINTS)
            m.setattr(k, "BLOCK_EDGES", k.INTERPRETED_BLOCK_EDGES)
        else:
            m.setattr(k, "INTERPRETED_BLOCK_POINTS", k.BLOCK_POINTS)
            m.setattr(k, "INTERPRETED_BLOCK_EDGES", k.BLOCK_EDGES)
        tiled = signed_distance_to_edges(*args, backend="triton")
    assert torch.equal(wide.valid, tiled.valid) and torch.equal(wide.edge, tiled.edge)
    torch.testing.assert_close(wide.distance, tiled.distance, rtol=0, atol=1e-12)


def test_zero_length_edges_empty_areas_and_lane_less_batches(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Duplicate vertices, a scene without edges, a batch without centrelines: finite, exact."""
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    area = DrivableArea.from_rings([[square], []], dtype=torch.float64)
    # Zero-length edges next to every vertex (the map layer removes duplicates; the kernel
    # contract allows them): start == end copies of each edge's start, normal of that vertex.
    start = torch.cat([area.start, area.start], 1)
    end = torch.cat([area.end, area.start], 1)
    start_normal = torch.cat([area.start_normal, area.start_normal], 1)
    end_normal = torch.cat([area.end_normal, area.start_normal], 1)
    edge_mask = torch.cat([area.mask, area.mask], 1)
    points = torch.tensor(
        [[[4.0, 5.0], [-1.0, -1.0], [0.0, 0.0], [12.0, 5.0], [5.0, 0.0]]] * 2,
        dtype=torch.float64,
    )
    mask = torch.ones(points.shape[:2], dtype=torch.bool)
    results = {}
    for backend in ("triton", "numba", "torch"):
        device = DEVICE if backend == "triton" else torch.device("cpu")
        leaf = points.clone().to(device).requires_grad_(True)
        tensors = (start, end, start_normal, end_normal, edge_mask)
        out = signed_distance_to_edges(
            leaf, mask.to(device), *(t.to(device) for t in tensors), backend=backend
        )
        (grad,) = torch.autograd.grad(out.distance.sum(), leaf)
        results[backend] = (out.distance.detach().cpu(), out.valid.cpu(), grad.cpu())
    # Hand values: inside -4, corner outside sqrt(2), on the vertex 0, right side 2, on an edge 0.
    expected = torch.tensor([-4.0, 2**0.5, 0.0, 2.0, 0.0], dtype=torch.float64)
    distance, valid, grad = results["triton"]
    torch.testing.assert_close(distance[0], expected, rtol=0, atol=1e-12)
    assert valid[0].all() and not valid[1].any() and torch.all(distance[1] == 0)
    assert torch.isfinite(grad).all() and torch.all(grad[1] == 0)
    for reference in ("numba", "torch"):
        for ours, theirs in zip(results["triton"], results[reference], strict=True):
            assert torch.equal(ours, theirs) or torch.allclose(ours, theirs, rtol=0, atol=1e-12)

    monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", "triton")
    pred = points[:1].reshape(1, 1, 5, 2).expand(2, 2, 5, 2).contiguous().requires_grad_(True)
    lanes = Centerlines.from_polylines([[], []], dtype=torch.float64)
    loss = direction_consistency_loss(pred.to(DEVICE), lanes.to(device=DEVICE))
    assert torch.all(loss == 0)
    offroad = offroad_loss(pred.to(DEVICE), area.to(device=DEVICE), valid=None)
    offroad.sum().backward()
    assert pred.grad is not None and torch.isfinite(pred.grad).all()
    assert torch.all(offroad[1] == 0) and torch.all(pred.grad[1] == 0)


def test_backend_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    """``triton`` is forced by name or environment; the interpreter is needed on CPU."""
    cpu = torch.device("cpu")
    monkeypatch.setenv("ONTRACK_SEARCH_BACKEND", "triton")
    if not CUDA:
        assert resolve_backend("auto", cpu) == "triton"
    with pytest.raises(ValueError, match="built-in cost"):
        resolve_backend("triton", cpu, custom_cost=True)
    monkeypatch.delenv("ONTRACK_SEARCH_BACKEND")
    assert resolve_backend("auto", cpu) == "numba"
    monkeypatch.setenv("TRITON_INTERPRET", "0")
    with pytest.raises(ValueError, match="TRITON_INTERPRET=1"):
        resolve_backend("triton", cpu)
    assert resolve_backend("auto", torch.device("cuda")) == "triton"


@pytest.mark.skipif(not CUDA, reason="needs a CUDA device (torch.cuda.set_sync_debug_mode)")
def test_no_host_synchronisation_on_cuda(loss_cases: list) -> None:
    """Forward and backward of the three losses and the metrics never wait for the GPU."""
    from ontrack.losses import AuxiliaryLoss, LossWeights
    from ontrack.metrics import MAP_METRICS, compute_metrics

    _, pred, area, centerlines, start = loss_cases[0]
    area = area.to(device=DEVICE)
    lanes = centerlines.to(device=DEVICE)
    start = start.to(DEVICE)
    objective = AuxiliaryLoss(LossWeights(offroad=1.0, direction=1.0, diversity=1.0))
    leaf = pred.to(DEVICE).requires_grad_(True)
    torch.cuda.synchronize()
    for checks in (True, False):
        previous = ontrack.set_checks(checks)
        torch.cuda.set_sync_debug_mode("error")
        try:
            out = objective(leaf, area=area, centerlines=lanes, start=start)
            out.total.backward()
            with torch.no_grad():
                compute_metrics(
                    list(MAP_METRICS),
                    leaf,
                    area=area,
                    centerlines=lanes,
                    start=start,
                )
        finally:
            torch.cuda.set_sync_debug_mode("default")
            ontrack.set_checks(previous)
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all()


_COMPILE_CHECK = """
import triton
from triton.backends.compiler import GPUTarget
from triton.compiler import ASTSource

from ontrack.geometry import _triton_kernels as k

f, b, i = "*fp64", "*i1", "*i64"
points = {"points_ptr": f, "point_mask_ptr": b}
edges = {"start_ptr": f, "end_ptr": f, "start_normal_ptr": f, "end_normal_ptr": f}
segments = {"start_ptr": f, "end_ptr": f, "seg_mask_ptr": b, "seg_heading_ptr": f}
blocks = {"BLOCK_P": 64, "BLOCK_E": 64}
kernels = [
    (k._nearest_kernel,
     {**points, "heading_ptr": f, "defined_ptr": b, **segments, "index_ptr": i, "found_ptr": b,
      "P": "i32", "E": "i32", "dead_zone": "fp32", "margin": "fp32"},
     {"HEADING": True, **blocks}),
    (k._signed_distance_kernel,
     {**points, **edges, "edge_mask_ptr": b, "distance_ptr": f, "gradient_ptr": f,
      "found_ptr": b, "index_ptr": i, "P": "i32", "E": "i32"},
     blocks),
    (k._hinge_sums_kernel,
     {**points, **edges, "edge_mask_ptr": b, "sums_ptr": f, "valid_ptr": b, "gradient_ptr": f,
      "G": "i32", "T": "i32", "E": "i32", "margin": "fp32"},
     {"BLOCK_T": 64, "BLOCK_E": 64}),
    (k._direction_kernel,
     {"points_ptr": f, "heading_ptr": f, "point_mask_ptr": b, "defined_ptr": b, **segments,
      "cost_ptr": f, "gradient_ptr": f, "found_ptr": b, "index_ptr": i, "P": "i32", "E": "i32",
      "dead_zone": "fp32", "margin": "fp32"},
     blocks),
]
for kernel, signature, constants in kernels:
    full = {**signature, **dict.fromkeys(constants, "constexpr")}
    compiled = triton.compile(
        ASTSource(kernel, full, constexprs=constants), target=GPUTarget("cuda", 90, 32)
    )
    assert compiled.asm["cubin"], kernel
print("compiled", len(kernels))
"""


def test_kernels_compile_for_an_h100() -> None:
    """The interpreter runs the kernels as Python; this compiles them (ptxas included) for
    sm_90 without a GPU, so that what only the compiler rejects fails in CI too."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    env["TRITON_DEFAULT_FP_FUSION"] = "1"
    done = subprocess.run(
        [sys.executable, "-c", _COMPILE_CHECK],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "compiled 4" in done.stdout
