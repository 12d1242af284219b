"""The ``bench`` command of the ``ontrack`` command line: benchmarks that print their figures.

``ontrack bench NAME [options]`` runs the benchmark :data:`ontrack.bench.BENCHMARKS` names;
the parser lists them without importing any (``ontrack bench NAME -h`` shows its options).
"""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_bench_commands"]


def _bench(args: argparse.Namespace) -> int:
    from ontrack.bench import run_benchmark

    return run_benchmark(args.benchmark, list(args.rest))


def add_bench_commands(subparsers: Any) -> None:
    """Register ``bench NAME [options]`` on an ``argparse`` subparsers object."""
    from ontrack.bench import BENCHMARKS

    listing = "\n".join(f"  {name:16s} {text}" for name, (_, text) in BENCHMARKS.items())
    bench = subparsers.add_parser(
        "bench",
        help="benchmarks that print their figures (ontrack bench -h lists them)",
        description="Run a benchmark; 'ontrack bench NAME -h' shows its options.",
        epilog=f"benchmarks:\n{listing}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    bench.add_argument("benchmark", choices=sorted(BENCHMARKS), metavar="NAME", help="benchmark")
    bench.add_argument("rest", nargs=argparse.REMAINDER, help="the benchmark's own options")
    bench.set_defaults(handler=_bench)
