"""``ontrack data cache-list`` / ``data cache-clear``: show and empty the automatic read cache.

The read cache is :mod:`ontrack.data.cache.read_cache`; both commands take ``--read-cache DIR``
(:func:`~ontrack.cli.sample_arguments.add_read_cache_arguments`) and ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from ontrack.cli.sample_arguments import add_read_cache_arguments

__all__ = ["add_cache_commands"]


def _print_json(directory: Any, entries: Sequence[Any], clear: bool) -> None:
    records = [
        {
            "path": str(e.path),
            "source": e.source,
            "samples": e.num_samples,
            "bytes": e.size,
            "created": e.created,
        }
        for e in entries
    ]
    total = sum(e.size for e in entries)
    key = "removed" if clear else "entries"
    print(json.dumps({"directory": str(directory), key: records, "bytes": total}, sort_keys=True))


def _cache_entries(args: argparse.Namespace, clear: bool) -> int:
    from ontrack.data.cache import clear_read_cache, list_read_cache, read_cache_dir

    directory = read_cache_dir(True)
    assert directory is not None  # True: never off
    command = "cache-clear" if clear else "cache-list"
    try:
        entries = clear_read_cache(directory) if clear else list_read_cache(directory)
    except OSError as exc:
        print(f"ontrack data {command}: error: {directory}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _print_json(directory, entries, clear)
        return 0
    for e in entries:
        print(f"{e.size / 1e6:9.1f} MB  {e.num_samples:7d} samples  {e.created}  {e.source}")
        print(f"{'':12}{e.path}")
    total = sum(e.size for e in entries)
    verb = "removed" if clear else "in"
    print(f"{len(entries)} entries, {total / 1e6:.1f} MB {verb} the read cache {directory}")
    return 0


def _cache_list(args: argparse.Namespace) -> int:
    return _cache_entries(args, clear=False)


def _cache_clear(args: argparse.Namespace) -> int:
    return _cache_entries(args, clear=True)


def add_cache_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``cache-list`` and ``cache-clear`` to the ``data`` command's subcommands."""
    for name, handler, text in (
        ("cache-list", _cache_list, "list the read cache's entries (source, samples, size)"),
        ("cache-clear", _cache_clear, "remove the read cache's entries (nothing else)"),
    ):
        c = sub.add_parser(name, help=text)
        c.add_argument("--json", action="store_true", help="print one JSON object")
        add_read_cache_arguments(c, bypass=False)
        c.set_defaults(handler=handler)
