"""Bytes per sample (by shard array) and load samples/s of prepared caches.

Run ``ontrack bench cache [--data DIR] [--out DIR] [--passes 5] [--only NAME ...]``. Each source
of the sample data (Argoverse 2, the nuScenes prediction samples, the nuScenes mini scenes with
the drivable-area GeoJSON, Waymo through ScenarioNet) and ``synthetic:200`` is prepared with
the default :class:`~ontrack.data.samples.SampleConfig` (AutoBots' inputs) in this process, or
reused from ``--out`` (a cache of the same key is not prepared again). Printed per source: the
cache's bytes per sample, split by shard array (the rest is zip and ``.npy`` headers), and the
load throughput: iterating :class:`~ontrack.data.cache.SampleDataset` through a ``DataLoader``
with the datamodule's defaults (batch 32, no workers,
:func:`~ontrack.data.samples.collate_samples` in float32), in order and shuffled (as training
draws), in samples per CPU-second and per wall-second: the median and the best of ``--passes``
passes after one warm-up (the warm-up pays the shards' SHA-256 check and the
one-time resolving of their columns). The load average is
printed with them: the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections import Counter
from functools import partial
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from ontrack.data.cache import ReaderOptions, SampleDataset, mmap_npz, prepare_cache
from ontrack.data.samples import collate_samples

#: name -> (source relative to the data root, or a synthetic spec; nuScenes map directory).
SOURCES: dict[str, tuple[str, str | None]] = {
    "argoverse2": ("argoverse2", None),
    "nuscenes-prediction": ("nuscenes-prediction-samples", None),
    "nuscenes-mini": ("nuscenes-mini-scenes", "nuscenes-drivable-area"),
    "waymo": ("waymo-scenarionet", None),
    "synthetic": ("synthetic:200", None),
}


def array_bytes(cache: Path) -> tuple[Counter[str], int, int]:
    """Bytes of each shard array summed over a cache's shards.

    Returns:
        ``(bytes by array name, shard file bytes, samples)``.
    """
    ds = SampleDataset(cache)
    per_array: Counter[str] = Counter()
    files = 0
    for path in ds.shard_files:
        files += path.stat().st_size
        for name, array in mmap_npz(path).items():
            per_array[name] += int(array.nbytes)
    return per_array, files, ds.num_samples_total


def load_rates(
    cache: Path, passes: int, batch_size: int = 32, shuffle: bool = False
) -> tuple[list[float], list[float]]:
    """Samples per CPU-second and per wall-second of full DataLoader passes (after a warm-up).

    The dataset is built once, as a DataModule does, so only the warm-up pass verifies shards.

    Returns:
        ``(per CPU-second, per wall-second)``, one rate per timed pass.
    """
    ds = SampleDataset(cache)
    loader = DataLoader(
        ds,
        batch_size=batch_size,
        shuffle=shuffle,
        collate_fn=partial(collate_samples, dtype=torch.float32),
        generator=torch.Generator().manual_seed(0),
    )
    cpu, wall = [], []
    for k in range(passes + 1):
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in loader:
            pass
        if k:
            cpu.append(len(ds) / (time.process_time() - c0))
            wall.append(len(ds) / (time.perf_counter() - w0))
    return cpu, wall


def _report(name: str, cache: Path, passes: int) -> None:
    per_array, files, n = array_bytes(cache)
    print(f"\n{name}: {n} samples, {files / n / 1000:.1f} KB per sample ({cache})")
    for array, size in per_array.most_common():
        print(f"  {array:28s} {size / n:12.0f} B  {100 * size / files:5.1f} %")
    print(f"  {'(headers)':28s} {(files - sum(per_array.values())) / n:12.0f} B")
    for order, shuffle in (("in order", False), ("shuffled", True)):
        cpu, wall = load_rates(cache, passes, shuffle=shuffle)
        print(
            f"  load {order}: median {statistics.median(cpu):.0f} (best {max(cpu):.0f}) samples "
            f"per CPU-s, median {statistics.median(wall):.0f} (best {max(wall):.0f}) samples/s "
            f"wall (load average {os.getloadavg()[0]:.2f})"
        )


def main(argv: list[str] | None = None) -> int:
    """Prepare (or reuse) each source's cache and print its bytes and load rates."""
    parser = argparse.ArgumentParser(prog="python -m ontrack.bench cache", description=__doc__)
    parser.add_argument(
        "--data", type=Path, default=Path(os.environ.get("ONTRACK_SAMPLE_DATA", "../shared/data"))
    )
    parser.add_argument("--out", type=Path, help="cache root to prepare into / reuse (temporary)")
    parser.add_argument("--passes", type=int, default=5, help="timed passes per cache")
    parser.add_argument("--only", nargs="+", choices=sorted(SOURCES), help="these sources only")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as in DataLoader workers; keeps CPU-seconds comparable
    with tempfile.TemporaryDirectory(prefix="ontrack-bench-cache-") as tmp:
        out = args.out or Path(tmp)
        for name in args.only or SOURCES:
            source, maps = SOURCES[name]
            path = source if source.startswith("synthetic:") else str(args.data / source)
            options = ReaderOptions(nuscenes_map_root=str(args.data / maps) if maps else None)
            t0 = time.perf_counter()
            res = prepare_cache(path, out, options=options)
            print(f"{name}: prepared in {time.perf_counter() - t0:.1f} s", flush=True)
            _report(name, res.path, args.passes)
    return 0
