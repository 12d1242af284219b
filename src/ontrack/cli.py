"""Command line: ``ontrack demo``, ``ontrack bench losses``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence


def _demo(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from ontrack.demo import run_demo

    console = Console()
    with console.status("generating synthetic scenes, scoring and refining predictions"):
        results = run_demo(args.scenes, args.seed, args.steps)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    table = Table(title=f"ontrack quick start: {args.scenes} synthetic scenes, 6 modes, 6 s")
    table.add_column("metric")
    table.add_column("constant-speed modes", justify="right")
    table.add_column(f"after {args.steps} refinement steps", justify="right")
    for name, value in results["initial"].items():
        table.add_row(name, f"{value:.3f}", f"{results['refined'][name]:.3f}")
    console.print(table)
    console.print(
        "offroad / direction: paper-compatible loss values (metre-steps per mode); "
        "rates are fractions of modes / points."
    )
    return 0


def _bench(args: argparse.Namespace) -> int:
    from ontrack.bench.__main__ import main as bench_main

    return bench_main(list(args.rest))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ontrack`` command."""
    parser = argparse.ArgumentParser(prog="ontrack", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser("demo", help="offline quick start on synthetic scenes")
    demo.add_argument("--scenes", type=int, default=32)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--steps", type=int, default=40)
    demo.add_argument("--json", action="store_true", help="print the metrics as JSON")
    demo.set_defaults(handler=_demo)
    from ontrack.data.commands import add_data_commands

    add_data_commands(commands)
    from ontrack.training.commands import add_training_commands

    add_training_commands(commands)
    from ontrack.evaluation.commands import add_evaluation_commands

    add_evaluation_commands(commands)
    from ontrack.evaluation.report_commands import add_report_commands

    add_report_commands(commands)
    bench = commands.add_parser("bench", help="benchmarks (see python -m ontrack.bench -h)")
    bench.add_argument("rest", nargs=argparse.REMAINDER)
    bench.set_defaults(handler=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ontrack`` command."""
    args = build_parser().parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    return handler(args)


if __name__ == "__main__":
    sys.exit(main())
