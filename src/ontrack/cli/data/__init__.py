"""The ``data`` command group of the ``ontrack`` command line, one module per command.

- :mod:`~ontrack.cli.data.prepare`: ``data prepare`` builds a sample cache;
- :mod:`~ontrack.cli.data.inspect`: ``data inspect`` counts windows, skipped files and reasons,
  and the ground truth on the drivable area;
- :mod:`~ontrack.cli.data.export`: ``data export`` writes the samples to predict;
- :mod:`~ontrack.cli.data.cache`: ``data cache-list`` / ``data cache-clear`` show and empty the
  read cache.

Wire them into a top-level parser with :func:`add_data_commands`; each subcommand sets
``handler``, a function of the parsed :class:`argparse.Namespace` returning an exit code. The
options they share with ``evaluate`` and ``plot`` live in :mod:`ontrack.cli.sample_arguments`.
"""

from __future__ import annotations

import argparse

from ontrack.cli.data.cache import add_cache_commands
from ontrack.cli.data.export import add_export_command
from ontrack.cli.data.inspect import add_inspect_command, future_on_drivable, inspect_source
from ontrack.cli.data.prepare import add_prepare_command
from ontrack.cli.sample_arguments import add_read_cache_arguments

__all__ = [
    "add_data_commands",
    "add_read_cache_arguments",
    "future_on_drivable",
    "inspect_source",
]


def add_data_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``data prepare|inspect|export|cache-list|cache-clear`` to a parser's subcommands.

    Args:
        subparsers: the object returned by ``parser.add_subparsers()``.
    """
    data = subparsers.add_parser("data", help="prepare and inspect agent-centric samples")
    sub = data.add_subparsers(dest="data_command", required=True)
    add_prepare_command(sub)
    add_inspect_command(sub)
    add_export_command(sub)
    add_cache_commands(sub)
