"""The ``ontrack`` command.

Building the parser imports no torch, Lightning or Hydra: each package adds its commands with an
``add_<x>_commands(subparsers)`` function whose parsers are plain ``argparse`` and whose handlers
import what they need. So ``ontrack --help``, ``demo``, ``data`` and ``bench`` work on the base
install; ``train`` / ``finetune`` need the ``train`` extra and say so.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

_DESCRIPTION = """\
Keep trajectory predictions on the road: map-compliance losses and metrics, data tools, training.

start here:
  ontrack demo                       15-second tour on synthetic scenes (no download)
  ontrack data inspect DATA          windows, skipped files and reasons, GT on the drivable area
  ontrack train                      train the main job (needs: pip install "ontrack[train]")

'ontrack COMMAND -h' explains each command.
"""


def _demo(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from ontrack.demo import run_demo

    for name in ("scenes", "steps"):
        if getattr(args, name) < 1:
            print(f"ontrack demo: error: --{name} must be at least 1", file=sys.stderr)
            return 2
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


def add_demo_commands(subparsers: Any) -> None:
    """Register ``demo`` on an ``argparse`` subparsers object."""
    demo = subparsers.add_parser(
        "demo",
        help="15-second tour: score and refine predictions on synthetic scenes",
        description="Score constant-speed predictions (6 modes, 6 s) on synthetic roads and "
        "intersections, then refine them by gradient descent on the auxiliary losses.",
    )
    demo.add_argument("--scenes", type=int, default=32, help="synthetic scenes (default 32)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    demo.add_argument("--steps", type=int, default=40, help="refinement steps (default 40)")
    demo.add_argument("--json", action="store_true", help="print the metrics as JSON")
    demo.set_defaults(handler=_demo)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ontrack`` command (imports no torch / Lightning / Hydra)."""
    from ontrack.bench import add_bench_commands
    from ontrack.cli.data import add_data_commands
    from ontrack.cli.evaluate import add_evaluation_commands
    from ontrack.cli.report import add_report_commands
    from ontrack.cli.train import add_training_commands

    parser = argparse.ArgumentParser(
        prog="ontrack",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # One line per package; each add_<x>_commands builds parsers only (handlers import).
    add_demo_commands(commands)
    add_data_commands(commands)
    add_training_commands(commands)
    add_evaluation_commands(commands)
    add_report_commands(commands)
    add_bench_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ontrack`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except KeyboardInterrupt:
        # Every output was claimed (ontrack.io): what this command wrote is gone again, and
        # earlier results were never touched. A training run handles SIGINT itself (resumable).
        print(
            f"ontrack {args.command}: interrupted (an unfinished output is removed, never kept "
            "as a result; a training run keeps its last checkpoint to resume from)",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
