"""Benchmarks that print their figures: ``ontrack bench NAME`` (``ontrack bench -h`` lists them).

Each benchmark is a module with a ``main(argv) -> int``; :data:`BENCHMARKS` names them with a
one-line description, so the ``bench`` parser (:mod:`ontrack.cli.bench`) is built without
importing them.
"""

from __future__ import annotations

import importlib

__all__ = ["BENCHMARKS", "run_benchmark"]

#: name -> (module with ``main(argv)``, one-line description).
BENCHMARKS: dict[str, tuple[str, str]] = {
    "losses": (
        "ontrack.bench.losses",
        "time and peak memory of the three losses per batch size (real nuScenes samples,\n"
        "                   both search backends, the all-pairs offroad next to it)",
    ),
    "models": (
        "ontrack.bench.models",
        "parameter counts and CPU forward+backward time of AutoBots and Wayformer",
    ),
    "training": (
        "ontrack.bench.training",
        "training samples/s of paper-size AutoBots and Wayformer on real samples, +/- aux losses",
    ),
    "evaluation": (
        "ontrack.bench.evaluation",
        "samples/s of ontrack evaluate against the training loop's validation pass (CKPT --data)",
    ),
    "cache": (
        "ontrack.bench.cache",
        "bytes per sample by shard array and DataLoader load samples/s of each source's cache",
    ),
    "attack": (
        "ontrack.bench.attack",
        "scene attack of a batch (all 18 variants) against one forward pass of the small AutoBots",
    ),
    "prepare": (
        "ontrack.bench.prepare",
        "data prepare samples/s per worker for each real source (start, first pass, steady)",
    ),
    "attack-fidelity": (
        "ontrack.bench.attack_fidelity",
        "does the attacked drivable area follow the bent road? (every real sample, ~10 min)",
    ),
}


def run_benchmark(name: str, argv: list[str]) -> int:
    """Run benchmark ``name`` with its own arguments; returns its exit code."""
    module = importlib.import_module(BENCHMARKS[name][0])
    code: int = module.main(argv)
    return code
