"""``ontrack data export SOURCE --out FILE.parquet``: the samples to predict, as a file.

Writes one row per sample (its keys, world-frame history and future) with
:func:`ontrack.data.export.export_samples`; the file is never overwritten.
"""

from __future__ import annotations

import argparse
import sys

from ontrack.cli.sample_arguments import (
    add_sample_arguments,
    config_from_args,
    explain_no_samples,
    reader_options,
)

__all__ = ["add_export_command"]


def _export(args: argparse.Namespace) -> int:
    from ontrack.data.cache import CacheError
    from ontrack.data.export import export_samples

    try:
        result = export_samples(
            args.source,
            args.out,
            config_from_args(args),
            format=args.format,
            options=reader_options(args),
            limit=args.limit,
        )
    except (FileExistsError, FileNotFoundError, ValueError, CacheError) as exc:
        print(f"ontrack data export: error: {exc}", file=sys.stderr)
        explain_no_samples(exc, args)
        return 2
    print(f"{result.samples} samples -> {result.path}")
    for reason, n in result.skipped.items():
        print(f"  skipped {reason}: {n}")
    return 0


def add_export_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``export`` to the ``data`` command's subcommands."""
    e = sub.add_parser("export", help="write the samples (keys, world-frame history and future)")
    e.add_argument("source", help="data path, synthetic:N[:SEED], or a cache directory")
    e.add_argument("--out", required=True, help="Parquet file to create (never overwritten)")
    e.add_argument("--limit", type=int, help="export only the first N samples")
    add_sample_arguments(e)
    e.set_defaults(handler=_export)
