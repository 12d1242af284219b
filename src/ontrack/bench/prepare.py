"""Samples/s of ``ontrack data prepare`` per worker, for each real source.

Run ``ontrack bench prepare [--data DIR] [--repeats 3] [--sources NAME ...]`` (``DIR`` defaults
to ``$ONTRACK_SAMPLE_DATA``). Each source is measured in a fresh Python process, as one prepare
worker sees it (torch on one thread), in three parts:

- start: the imports a worker needs (``ontrack.data.cache``: torch, shapely, numba, ...);
- first pass: reading every unit of the source and cutting its samples once, first-use costs
  included (the ``av2`` package's import for Argoverse 2, loading the compiled crop kernels, a
  city's GeoJSON map);
- steady: the best of ``repeats`` further passes, each with the per-scene drivable-area memo
  emptied first: the rate a worker keeps on a large source.

``whole`` is samples / (start + first pass). Shards are not written (their format has its own
benchmark). Times are CPU seconds of the measuring process (``time.process_time``), which other
load on the machine inflates less than wall time; the load average is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: Source directory under the data root -> its nuScenes map directory (or None).
SOURCES: dict[str, str | None] = {
    "argoverse2": None,
    "nuscenes-prediction-samples": None,
    "nuscenes-mini-scenes": "nuscenes-drivable-area",
    "waymo-scenarionet": None,
}


def _one_pass(units: Sequence[Any], options: Any, map_root: str | None) -> tuple[int, float]:
    """Read and cut every unit once, as a prepare worker does; ``(samples, CPU seconds)``."""
    from ontrack.data.cache.units import iter_unit_samples
    from ontrack.data.samples import SampleConfig

    config = SampleConfig()
    start = time.process_time()
    samples = sum(len(got) for _, got, _ in iter_unit_samples(units, config, options, map_root))
    return samples, time.process_time() - start


def measure_source(data: Path, source: str, repeats: int) -> dict[str, Any]:
    """Measure one source in this process (call it in a fresh one; see the module docs).

    Returns:
        ``source``, ``samples``, ``start_s``, ``first_s`` and ``steady_s`` (CPU seconds).
    """
    t0 = time.process_time()
    import torch

    from ontrack.data.cache.units import list_units
    from ontrack.data.readers.registry import ReaderOptions
    from ontrack.data.samples import map_context

    start_s = time.process_time() - t0
    torch.set_num_threads(1)
    root = SOURCES[source]
    options = ReaderOptions(nuscenes_map_root=str(data / root) if root else None)
    units, _, map_root = list_units(data / source, "auto", options)
    samples, first_s = _one_pass(units, options, map_root)
    steady_s = float("inf")
    for _ in range(repeats):
        map_context._AREA_CACHE.clear()
        steady_s = min(steady_s, _one_pass(units, options, map_root)[1])
    return {
        "source": source,
        "samples": samples,
        "start_s": start_s,
        "first_s": first_s,
        "steady_s": steady_s,
    }


def _rate(samples: int, seconds: float) -> float:
    return samples / seconds if seconds > 0 else float("inf")


def main(argv: Sequence[str] | None = None) -> int:
    """Print samples/s per source (one fresh process each); see the module docs."""
    parser = argparse.ArgumentParser(prog="ontrack bench prepare", description=__doc__)
    parser.add_argument(
        "--data", type=Path, default=Path(os.environ.get("ONTRACK_SAMPLE_DATA", "../shared/data"))
    )
    parser.add_argument("--repeats", type=int, default=3, help="steady-state passes (best kept)")
    parser.add_argument("--sources", nargs="+", choices=sorted(SOURCES), default=list(SOURCES))
    parser.add_argument("--one", choices=sorted(SOURCES), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:  # the fresh process of one source
        print(json.dumps(measure_source(args.data.resolve(), args.one, args.repeats)))
        return 0
    missing = [s for s in args.sources if not (args.data / s).is_dir()]
    if missing:
        print(f"ontrack bench prepare: error: {args.data} lacks {missing}", file=sys.stderr)
        return 2
    print(
        f"data prepare, one worker, CPU seconds (load average {os.getloadavg()[0]:.2f}); "
        "samples/s: whole = samples / (start + first pass), steady = best later pass"
    )
    print(
        f"{'source':28s} {'samples':>7s} {'start s':>8s} {'first s':>8s} {'steady s':>8s} "
        f"{'whole/s':>8s} {'steady/s':>8s}"
    )
    for source in args.sources:
        command = [sys.executable, "-m", "ontrack.bench.prepare", "--one", source]
        command += ["--data", str(args.data), "--repeats", str(args.repeats)]
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(f"ontrack bench prepare: {source} failed:\n{done.stderr}", file=sys.stderr)
            return 1
        row = json.loads(done.stdout.strip().splitlines()[-1])
        n, start_s, first_s, steady_s = (
            row["samples"],
            row["start_s"],
            row["first_s"],
            row["steady_s"],
        )
        print(
            f"{source:28s} {n:7d} {start_s:8.2f} {first_s:8.2f} {steady_s:8.2f} "
            f"{_rate(n, start_s + first_s):8.1f} {_rate(n, steady_s):8.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
