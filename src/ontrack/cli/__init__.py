"""The ``ontrack`` command: :func:`main` and :func:`build_parser`.

One module per command group adds its commands with an ``add_<x>_commands(subparsers)``
function whose parsers are plain ``argparse`` and whose handlers import what they need:
:mod:`~ontrack.cli.demo`, :mod:`~ontrack.cli.data` (one module per ``data`` subcommand),
:mod:`~ontrack.cli.train`, :mod:`~ontrack.cli.evaluate`, :mod:`~ontrack.cli.attack`,
:mod:`~ontrack.cli.report`,
:mod:`~ontrack.cli.plot`, :mod:`~ontrack.cli.study` (``sweep``, ``study``) and
:mod:`~ontrack.cli.bench`; the options of every command that reads a source are in
:mod:`~ontrack.cli.sample_arguments`. Building the parser imports no torch, Lightning or Hydra,
so ``ontrack --help``, ``demo``, ``data`` and ``bench`` work on the base install; ``train`` /
``finetune`` need the ``train`` extra and say so.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

_DESCRIPTION = """\
Keep trajectory predictions on the road: map-compliance losses and metrics, data tools, training.

start here:
  ontrack demo                       15-second tour on synthetic scenes (no download)
  ontrack data inspect DATA          windows, skipped files and reasons, GT on the drivable area
  ontrack train                      train the main job (needs: pip install "ontrack[train]")

'ontrack COMMAND -h' explains each command.
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ontrack`` command (imports no torch / Lightning / Hydra)."""
    from ontrack.cli.attack import add_attack_commands
    from ontrack.cli.bench import add_bench_commands
    from ontrack.cli.data import add_data_commands
    from ontrack.cli.demo import add_demo_commands
    from ontrack.cli.evaluate import add_evaluation_commands
    from ontrack.cli.plot import add_plot_commands
    from ontrack.cli.report import add_report_commands
    from ontrack.cli.study import add_study_command, add_sweep_command
    from ontrack.cli.train import add_training_commands

    parser = argparse.ArgumentParser(
        prog="ontrack",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    # One line per command group; each builds parsers only (handlers import). The order is
    # the order of 'ontrack --help'.
    add_demo_commands(commands)
    add_data_commands(commands)
    add_training_commands(commands)
    add_evaluation_commands(commands)
    add_attack_commands(commands)
    add_report_commands(commands)
    add_plot_commands(commands)
    add_sweep_command(commands)
    add_study_command(commands)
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
