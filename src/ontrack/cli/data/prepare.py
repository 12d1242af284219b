"""``ontrack data prepare SOURCE --out ROOT``: preprocess a source into a sample cache.

The cache goes to ``ROOT/<key>`` (a hash of the settings and the source files); shard jobs
(``--shard-index`` / ``--num-shards``) write their shards side by side and the last one to
finish writes the manifest. Exit status: 0 once the cache (or this job's part) is written, 1 for
a complete cache of 0 windows or, with ``--strict``, one that skipped a file, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ontrack.cli.sample_arguments import (
    add_sample_arguments,
    config_from_args,
    explain_no_samples,
    print_skipped_files,
    reader_options,
)

__all__ = ["add_prepare_command"]


def _result_record(result: Any) -> dict[str, Any]:
    """What ``--json`` prints of a :class:`~ontrack.data.cache.PrepareResult`."""
    out: dict[str, Any] = {
        "path": str(result.path),
        "key": result.key,
        "complete": result.complete,
        "shards_written": result.shards_written,
        "shards_reused": result.shards_reused,
        "samples_written": result.samples_written,
        "seconds": round(result.seconds, 3),
        "windows_per_second": round(result.samples_written / result.seconds, 2)
        if result.seconds > 0
        else None,
    }
    if result.manifest is not None:
        out["windows"] = result.manifest["num_samples"]
        out["skipped"] = result.manifest["skipped"]
        out["sources"] = result.manifest["sources"]
        out["skipped_files"] = [
            item for entry in out["sources"].values() for item in entry.get("skipped_files", [])
        ]
    return out


def _print_result(result: Any, out: dict[str, Any]) -> None:
    print(f"cache: {result.path}")
    print(
        f"shards written {result.shards_written}, reused {result.shards_reused}, "
        f"{result.samples_written} samples in {result.seconds:.1f} s"
    )
    if result.manifest is None:
        print("incomplete: other shard jobs have not finished (no manifest yet)")
        return
    print(f"windows: {out['windows']}")
    for reason, n in out["skipped"].items():
        print(f"  skipped {reason}: {n}")
    print_skipped_files(out["skipped_files"])


def _prepare(args: argparse.Namespace) -> int:
    from ontrack.data.cache import CacheError, prepare_cache

    try:
        result = prepare_cache(
            args.source,
            args.out,
            config_from_args(args),
            format=args.format,
            options=reader_options(args),
            workers=args.workers,
            shard_index=args.shard_index,
            num_shards=args.num_shards,
            units_per_shard=args.units_per_shard,
            progress=not args.json,
        )
    except (FileExistsError, FileNotFoundError, ValueError, CacheError) as exc:
        print(f"ontrack data prepare: error: {exc}", file=sys.stderr)
        explain_no_samples(exc, args)
        return 2
    out = _result_record(result)
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        _print_result(result, out)
    if result.manifest is None:
        return 0
    from ontrack.data.sources import file_message

    if args.strict and out["skipped_files"]:
        path, message = out["skipped_files"][0]
        print(
            f"ontrack data prepare: error (--strict): {file_message(path, message)} "
            f"({len(out['skipped_files'])} unreadable files in all)",
            file=sys.stderr,
        )
        return 1
    if out["windows"] == 0:
        print(f"ontrack data prepare: error: 0 windows from {args.source}", file=sys.stderr)
        return 1
    return 0


def add_prepare_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``prepare`` to the ``data`` command's subcommands."""
    p = sub.add_parser("prepare", help="preprocess a source into a sample cache")
    p.add_argument("source", help="data path, or synthetic:N[:SEED]")
    p.add_argument("--out", required=True, help="cache root (the cache goes to OUT/<key>)")
    p.add_argument("--workers", type=int, default=0, help="worker processes (0: in-process)")
    p.add_argument("--shard-index", type=int, default=0, help="this job's index")
    p.add_argument("--num-shards", type=int, default=1, help="number of parallel jobs")
    p.add_argument("--units-per-shard", type=int, default=32, help="source units per shard")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--strict", action="store_true", help="exit 1 if any file could not be read")
    add_sample_arguments(p, read_cache=False)
    p.set_defaults(handler=_prepare)
