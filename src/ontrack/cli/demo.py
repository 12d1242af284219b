"""The ``demo`` command of the ``ontrack`` command line: the offline quick start.

Scores constant-speed predictions on synthetic scenes and refines them by gradient descent on
the auxiliary losses (:func:`ontrack.demo.run_demo`), then prints the metrics before and after
as a table (or JSON); ``--figure FILE.png`` also draws them (:mod:`ontrack.viz.quickstart`).
Building the parser imports nothing heavy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_demo_commands"]


def _run(args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """The demo's metrics; with ``--figure``, the figure of the same run written first."""
    from ontrack.demo import run_demo

    if args.figure is None:
        return run_demo(args.scenes, args.seed, args.steps)
    from ontrack.data.synthetic import generate_scenes
    from ontrack.demo import build_batch, refine, score
    from ontrack.viz.quickstart import plot_quick_start, save_quick_start

    # run_demo's steps, keeping the batch and the refined modes for the figure (a test checks
    # that the numbers equal run_demo's).
    batch = build_batch(generate_scenes(args.scenes, seed=args.seed))
    refined = refine(batch, args.steps)
    results = {"initial": score(batch, batch.pred), "refined": score(batch, refined)}
    arguments = {"scenes": args.scenes, "seed": args.seed, "steps": args.steps}
    fig = plot_quick_start(batch, refined, results, arguments)
    save_quick_start(fig, args.figure, results, arguments)
    return results


def _demo(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    for name in ("scenes", "steps"):
        if getattr(args, name) < 1:
            print(f"ontrack demo: error: --{name} must be at least 1", file=sys.stderr)
            return 2
    if args.figure is not None and (
        Path(args.figure).suffix.lower() != ".png" or Path(args.figure).exists()
    ):
        message = f"--figure {args.figure}: expected a new .png file (never overwritten)"
        print(f"ontrack demo: error: {message}", file=sys.stderr)
        return 2
    console = Console()
    with console.status("generating synthetic scenes, scoring and refining predictions"):
        try:
            results = _run(args)
        except (FileExistsError, ValueError) as exc:
            print(f"ontrack demo: error: {exc}", file=sys.stderr)
            return 2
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
    if args.figure is not None:
        console.print(f"figure written to {args.figure}")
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
    demo.add_argument(
        "--figure",
        metavar="FILE.png",
        help="also draw the scenes whose constant-speed modes leave the road most, before and "
        "after refinement, with the metrics table (a new PNG; docs/quickstart_modes.png)",
    )
    demo.set_defaults(handler=_demo)
