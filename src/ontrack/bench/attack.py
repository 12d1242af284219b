"""Benchmark of the scene attack against one forward pass of the small AutoBots.

``python -m ontrack.bench attack [--data DIR] [--batch-size 32] [--repeats 7]`` cuts agent-centric
samples from the real nuScenes prediction samples, collates ``--batch-size`` of them and times,
interleaved in the same run (median of ``--repeats`` after one warm-up each):

- attacking the batch with all 18 variants of Table II (:func:`ontrack.attack.attack_batch`,
  densification included: nothing is reused between repeats) on the compiled (numba) path, and
  with ``--torch`` also on the pure-torch path (the one GPU batches take);
- one forward pass of ``build_model("autobots", preset="tiny")`` on the original batch
  (``torch.no_grad``, eval mode).

It prints the sizes (area edges and centreline points per scene before and after the
densification), the times and their ratio. The first call's compilation (or cache load) of the
attack kernels is printed first.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from ontrack.attack import TABLE_II_VARIANTS, attack_batch
from ontrack.data.batch import AgentBatch


def _times_ms(fn: Callable[[], object], repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def load_batch(data: Path, batch_size: int) -> AgentBatch:
    """A batch of ``batch_size`` real samples (nuScenes prediction samples, default settings)."""
    from ontrack.data.readers import read_scenes
    from ontrack.data.samples import collate_samples, extract_samples

    samples = []
    for scene in read_scenes(data / "nuscenes-prediction-samples"):
        samples.extend(extract_samples(scene)[0])
        if len(samples) >= batch_size:
            break
    if len(samples) < batch_size:
        raise SystemExit(
            f"--data {data}: found {len(samples)} samples, --batch-size asks for {batch_size}"
        )
    return collate_samples(samples[:batch_size])


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print its table."""
    parser = argparse.ArgumentParser(prog="python -m ontrack.bench attack", description=__doc__)
    parser.add_argument("--data", type=Path, default=Path("../shared/data"))
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--torch", action="store_true", help="also time the pure-torch path")
    args = parser.parse_args(argv)
    from ontrack.models import build_model

    batch = load_batch(args.data, args.batch_size)
    variants = list(TABLE_II_VARIANTS)

    def attack(backend: str) -> Callable[[], object]:
        return lambda: list(attack_batch(batch, variants, backend=backend))  # type: ignore[arg-type]

    start = time.perf_counter()
    attacked = list(attack_batch(batch, variants[:1]))
    print(f"first call (kernel compilation or cache load): {time.perf_counter() - start:.2f} s")
    model = build_model("autobots", preset="tiny", future_steps=batch.future.shape[1]).eval()

    def forward() -> object:
        with torch.no_grad():
            return model(batch)

    cases = {"attack numba": attack("numba"), "forward": forward}
    if args.torch:
        cases["attack torch"] = attack("torch")
    runs: dict[str, list[float]] = {name: [] for name in cases}
    for fn in cases.values():
        fn()  # warm-up
    for _ in range(args.repeats):  # interleaved, so that all of them see the same machine load
        for name, fn in cases.items():
            runs[name] += _times_ms(fn, 1)
    attacked = list(attack_batch(batch, variants))
    b = batch.batch_size
    edges = float(batch.area.mask.sum()) / b
    lines = float(batch.centerlines.mask.sum()) / b
    print(
        f"batch {b} real nuScenes samples, {len(variants)} variants, "
        f"{torch.get_num_threads()} torch threads"
    )
    print(f"area edges per scene {edges:.0f}, centreline points per scene {lines:.0f}; after the")
    print("densification (0.5 m) per kind:")
    for kind in ("smooth_turn", "double_turn", "ripple_road"):
        a = next(x.batch for x in attacked if x.kind == kind)
        print(
            f"  {kind:12s} edges {float(a.area.mask.sum()) / b:7.0f}  "
            f"centreline points {float(a.centerlines.mask.sum()) / b:7.0f}"
        )
    print(f"{'':28s}{'median ms':>10s}{'min ms':>10s}{'per variant':>13s}")
    for name, times in runs.items():
        is_attack = name.startswith("attack")
        per = statistics.median(times) / len(variants) if is_attack else float("nan")
        print(
            f"{name + (' (18 variants)' if is_attack else ' (AutoBots tiny)'):28s}"
            f"{statistics.median(times):10.1f}{min(times):10.1f}{per:13.2f}"
        )
    ratio = statistics.median(runs["attack numba"]) / statistics.median(runs["forward"])
    print(f"attack (numba, all 18 variants) / one forward pass: {ratio:.2f}")
    return 0
