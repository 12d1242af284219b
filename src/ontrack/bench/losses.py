"""Benchmark of the three losses on real nuScenes drivable areas.

``python -m ontrack.bench losses [--data DIR] [--sizes 1 8 32 128] [--repeats 5] [--device cuda]``
builds batches
from the nuScenes prediction samples (targets' true futures plus per-mode random-walk offsets, six
modes of 60 steps), with the drivable area clipped to a 200 m box around each target and, as a
second case, the whole map the sample carries (every boundary ring within 500 m). For each batch
size it times forward and forward+backward (median of ``--repeats`` after one warm-up) and
measures peak additional memory (torch CPU allocator, through the profiler, plus an upper bound of
the numba kernels' own workspace) of each loss, of the three together, of the offroad and
direction losses on the torch backend, and of a plain all-pairs broadcast formulation of the
offroad loss in the same run. The first call's cost (compilation or cache load) is printed
first. All-pairs sizes whose estimated memory passes ``--max-all-pairs-gb`` are skipped and
reported as such.

``--device cuda`` runs the same rows on the GPU: the default backend there is ``triton`` (the
tiled kernels of :mod:`ontrack.geometry._triton_kernels`, the only GPU kernels: the culled
design exists as the ``torch`` backend rows), timings are synchronised and peak memory is the
CUDA allocator's. It then also times one training step of AutoBots (paper size, ``--train-batch``
samples, fp16 autocast with a gradient scaler: Lightning's ``16-mixed``) with and without the
three losses (``--train-batch 0`` skips it; off by default on CPU, where bfloat16 is used).

The batches and the reference formulations live in :mod:`ontrack.bench.loss_cases`.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from ontrack.bench.loss_cases import (
    Case,
    all_pairs_bytes,
    all_pairs_offroad,
    build_cases,
    load_nuscenes_samples,
    ring_padded_bytes,
    ring_padded_offroad,
    to_device,
)
from ontrack.geometry import numba_workspace_bytes, resolve_backend
from ontrack.io import claim_output_file, to_jsonable
from ontrack.losses import (
    AuxiliaryLoss,
    LossWeights,
    direction_consistency_loss,
    diversity_loss,
    offroad_loss,
)

CPU = torch.device("cpu")


@dataclass
class Row:
    """One printed row: timings in milliseconds, memory in MiB."""

    case: str
    batch: int
    loss: str
    edges_per_scene: float
    forward_ms: float
    forward_backward_ms: float
    peak_mib: float
    note: str = ""


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_ms(fn: Callable[[], None], repeats: int, device: torch.device = CPU) -> float:
    fn()  # warm-up
    _synchronize(device)
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        fn()
        _synchronize(device)
        times.append(time.perf_counter() - begin)
    return 1000 * statistics.median(times)


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence file descriptor 2: the profiler's C++ layer logs two lines per use there."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def peak_memory_mib(fn: Callable[[], None], device: torch.device = CPU) -> float:
    """Peak additional memory of ``fn`` in bytes: the torch CPU allocator's, or the CUDA one's."""
    if device.type == "cuda":
        _synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        fn()
        _synchronize(device)
        return float(torch.cuda.max_memory_allocated(device) - base)
    from torch.profiler import ProfilerActivity, profile

    with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    with tempfile.TemporaryDirectory() as tmp:
        trace = os.path.join(tmp, "trace.json")
        prof.export_chrome_trace(trace)
        with open(trace) as handle:
            events = json.load(handle)["traceEvents"]
    memory = [e["args"] for e in events if e.get("name") == "[memory]"]
    if not memory:
        return 0.0
    base = memory[0]["Total Allocated"] - memory[0]["Bytes"]
    return max(m["Total Allocated"] for m in memory) - base if memory else 0.0


def _with_backend(backend: str, fn: Callable[[Tensor], Tensor]) -> Callable[[Tensor], Tensor]:
    """``fn`` run with the search backend forced through ``ONTRACK_SEARCH_BACKEND``."""

    def run(pred: Tensor) -> Tensor:
        previous = os.environ.get("ONTRACK_SEARCH_BACKEND")
        os.environ["ONTRACK_SEARCH_BACKEND"] = backend
        try:
            return fn(pred)
        finally:
            if previous is None:
                del os.environ["ONTRACK_SEARCH_BACKEND"]
            else:
                os.environ["ONTRACK_SEARCH_BACKEND"] = previous

    return run


def _loss_functions(case: Case) -> dict[str, Callable[[Tensor], Tensor]]:
    both = AuxiliaryLoss(LossWeights(offroad=1.0, direction=1.0, diversity=1.0))
    offroad = functools.partial(offroad_loss, area=case.area, reduction="mean")
    direction = functools.partial(
        direction_consistency_loss,
        centerlines=case.centerlines,
        start=case.start,
        reduction="mean",
    )
    return {
        "offroad": offroad,
        "offroad (torch backend)": _with_backend("torch", offroad),
        "direction": direction,
        "direction (torch backend)": _with_backend("torch", direction),
        "diversity": lambda p: diversity_loss(p, reduction="mean"),
        "all three": lambda p: (
            both(p, area=case.area, centerlines=case.centerlines, start=case.start).total
        ),
        "offroad all-pairs": lambda p: all_pairs_offroad(p, case.area),
        "offroad ring-padded": lambda p: ring_padded_offroad(p, case.rings, case.ring_mask),
    }


def _workspace_mib(case: Case, loss: str) -> float:
    """Memory the numba kernels take outside the torch allocator (upper bound), MiB."""
    area = numba_workspace_bytes(case.area.start, case.area.end, case.area.mask)
    points = case.centerlines.points
    lanes = numba_workspace_bytes(points, points, case.centerlines.mask)
    needed = {"offroad": area, "direction": lanes, "all three": max(area, lanes)}.get(loss, 0)
    return needed / 2**20


def measure(
    case: Case, repeats: int, max_all_pairs_gb: float, device: torch.device = CPU
) -> list[Row]:
    """Time and memory of every loss on one case (moved to ``device``)."""
    case = to_device(case, device)
    rows = []
    batch = case.pred.shape[0]
    edges = float(case.area.num_edges.double().mean())
    estimates = {
        "offroad all-pairs": all_pairs_bytes(case),
        "offroad ring-padded": ring_padded_bytes(case),
    }
    for name, fn in _loss_functions(case).items():
        needed = estimates.get(name, 0.0)
        if needed > max_all_pairs_gb * 2**30:
            estimate = needed / 2**30
            rows.append(
                Row(
                    case.name,
                    batch,
                    name,
                    edges,
                    math.nan,
                    math.nan,
                    math.nan,
                    f"skipped: ~{estimate:.0f} GB > {max_all_pairs_gb:.0f} GB",
                )
            )
            continue
        pred = case.pred.clone().requires_grad_(True)

        def forward(fn: Callable[[Tensor], Tensor] = fn, pred: Tensor = pred) -> None:
            with torch.no_grad():
                fn(pred)

        def forward_backward(fn: Callable[[Tensor], Tensor] = fn, pred: Tensor = pred) -> None:
            pred.grad = None
            torch.autograd.backward(fn(pred))

        slow = needed > 2**30
        reps = 1 if slow else repeats
        rows.append(
            Row(
                case.name,
                batch,
                name,
                edges,
                _median_ms(forward, reps, device),
                _median_ms(forward_backward, reps, device),
                peak_memory_mib(forward_backward, device) / 2**20
                + (_workspace_mib(case, name) if device.type == "cpu" else 0.0),
                f"median of {reps}" if reps != repeats else "",
            )
        )
    return rows


def print_table(rows: list[Row]) -> None:
    """Print the rows with the speed-up and memory ratio against the all-pairs offroad."""
    from rich.console import Console
    from rich.table import Table

    reference = {(r.case, r.batch): r for r in rows if r.loss == "offroad all-pairs"}
    offroad = {(r.case, r.batch): r for r in rows if r.loss == "offroad"}
    padded = {(r.case, r.batch): r for r in rows if r.loss == "offroad ring-padded"}
    table = Table(title="ontrack losses: (B, 6, 60, 2) predictions on real nuScenes drivable areas")
    for column in (
        "case",
        "B",
        "loss",
        "edges/scene",
        "fwd ms",
        "fwd+bwd ms",
        "peak MiB",
        "x offroad",
        "x faster",
        "x less memory",
        "vs ring-padded (time / memory)",
        "note",
    ):
        table.add_column(column, justify="left" if column in ("case", "loss", "note") else "right")
    for r in rows:
        ref = reference.get((r.case, r.batch))
        faster = less = versus = ""
        ours = r.loss in ("offroad", "offroad (torch backend)")
        if ours and ref is not None and not math.isnan(ref.forward_backward_ms):
            faster = f"{ref.forward_backward_ms / r.forward_backward_ms:.0f}"
            less = f"{ref.peak_mib / max(r.peak_mib, 1e-9):.0f}"
        ring = padded.get((r.case, r.batch))
        if ours and ring is not None and not math.isnan(ring.forward_backward_ms):
            time_ratio = ring.forward_backward_ms / r.forward_backward_ms
            memory_ratio = ring.peak_mib / max(r.peak_mib, 1e-9)
            versus = f"{time_ratio:.0f}x / {memory_ratio:.0f}x"
        base = offroad.get((r.case, r.batch))
        # fwd+bwd against the default offroad loss of the same case and batch (the reference)
        relative = (
            f"{r.forward_backward_ms / base.forward_backward_ms:.1f}"
            if base is not None and r.forward_backward_ms == r.forward_backward_ms
            else ""
        )
        table.add_row(
            r.case,
            str(r.batch),
            r.loss,
            f"{r.edges_per_scene:.0f}",
            f"{r.forward_ms:.1f}",
            f"{r.forward_backward_ms:.1f}",
            f"{r.peak_mib:.1f}",
            relative,
            faster,
            less,
            versus,
            r.note,
        )
    Console(width=180).print(table)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="ontrack bench losses", description=__doc__)
    parser.add_argument(
        "--data", type=Path, default=Path(os.environ.get("ONTRACK_SAMPLE_DATA", "../shared/data"))
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 32, 128])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--max-all-pairs-gb", type=float, default=16.0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    parser.add_argument("--out", type=Path, help="also write the rows as JSON here")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    parser.add_argument(
        "--train-batch",
        type=int,
        default=None,
        help="batch of the AutoBots training step (default: 128 on cuda, skipped on cpu; 0 skips)",
    )
    args = parser.parse_args(argv)
    if args.out is not None and args.out.exists():
        parser.error(f"--out {args.out}: already exists; choose a new file (never overwritten)")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available")
    scenes = load_nuscenes_samples(args.data)
    first = to_device(build_cases(scenes, 2)[0], device)
    backend = resolve_backend("auto", device)
    for name in ("offroad", "direction"):
        begin = time.perf_counter()
        torch.autograd.backward(
            _loss_functions(first)[name](first.pred.clone().requires_grad_(True))
        )
        _synchronize(device)
        print(
            f"first {name} call in this process ({backend} backend): "
            f"{time.perf_counter() - begin:.2f} s "
            "(numba and triton compile once per environment, then load their on-disk cache)"
        )
    rows: list[Row] = []
    for batch in args.sizes:
        for case in build_cases(scenes, batch):
            rows.extend(measure(case, args.repeats, args.max_all_pairs_gb, device))
    print_table(rows)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, float32, {where}; "
        f"rows without a backend use the default one here: {backend}"
    )
    train_batch = args.train_batch
    if train_batch is None:
        train_batch = 128 if device.type == "cuda" else 0
    if train_batch:
        print_training_step(device, train_batch, args.repeats)
    if args.out:
        text = json.dumps(to_jsonable(rows), indent=1).encode() + b"\n"
        with claim_output_file(args.out, what=f"--out {args.out}") as publish:
            publish(lambda f: f.write(text))
    return 0


def training_step_ms(device: torch.device, batch: int, repeats: int) -> tuple[float, float, int]:
    """One AutoBots (paper size) optimisation step under mixed precision, ms, without and with.

    Returns ``(without the three losses, with them, mean road-edge segments per scene)``.

    The batch is synthetic with the paper's input sizes (16 agents, 256 polylines of 20 points,
    21 + 60 steps, 6 modes; :func:`~ontrack.data.synthetic.batch.make_synthetic_batch`). Mixed
    precision as Lightning's ``16-mixed`` on CUDA (fp16 autocast, gradient scaler) and bfloat16
    autocast on CPU; the losses run in float32 on the model's predictions, as in
    :class:`~ontrack.training.module.TrajectoryLightningModule`.
    """
    from ontrack.data.synthetic.batch import make_synthetic_batch
    from ontrack.models.registry import build_model

    torch.manual_seed(0)
    data = make_synthetic_batch(
        batch,
        seed=0,
        num_agents=16,
        history_steps=21,
        future_steps=60,
        num_polylines=256,
        points_per_polyline=20,
    ).to(device)
    model = build_model("autobots", "paper", future_steps=60).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-4)
    cuda = device.type == "cuda"
    scaler = torch.amp.GradScaler(device.type, enabled=cuda)
    objective = AuxiliaryLoss(LossWeights(offroad=1.0, direction=1.0, diversity=1.0))
    area = data.area.to(dtype=torch.float32)
    lanes = data.centerlines.to(dtype=torch.float32)
    start = data.start.float()

    def step(with_losses: bool) -> None:
        optimiser.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.float16 if cuda else torch.bfloat16):
            output = model(data)
            loss, _ = model.loss(output, data)
        if with_losses:
            loss = objective(
                output.trajectories.float(),
                area=area,
                centerlines=lanes,
                start=start,
                original_loss=loss.float(),
            ).total
        torch.autograd.backward(scaler.scale(loss))
        scaler.step(optimiser)
        scaler.update()

    without = _median_ms(lambda: step(False), repeats, device)
    with_losses = _median_ms(lambda: step(True), repeats, device)
    edges = int(area.num_edges.double().mean())
    return without, with_losses, edges


def print_training_step(device: torch.device, batch: int, repeats: int) -> None:
    """Print :func:`training_step_ms` and the losses' share of the step."""
    without, with_losses, edges = training_step_ms(device, batch, repeats)
    share = (with_losses - without) / with_losses
    mode = "16-mixed (fp16 autocast + grad scaler)" if device.type == "cuda" else "bf16 autocast"
    print(
        f"AutoBots paper size, batch {batch}, {mode}, {edges} road-edge segments per scene: "
        f"training step {without:.1f} ms without, {with_losses:.1f} ms with the three losses "
        f"(losses {100 * share:.1f}% of the step; median of {repeats})"
    )
