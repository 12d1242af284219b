"""``ontrack attack export SOURCE --out DIR``: attacked scenes as files, for models from anywhere.

Writes one scene file per (sample, attack variant) with
:func:`ontrack.attack.export.export_attacked_scenes` (ScenarioNet pickles, or the Argoverse 2
layout for Argoverse 2 sources) and the manifest ``attack_manifest.parquet``; ``ontrack evaluate
--data DIR`` and any reader of the formats read them back, keyed by the export ids
``"{sample_id}#{kind}:{power}"``. The directory is never overwritten.
"""

from __future__ import annotations

import argparse
import json
import sys

from ontrack.cli.sample_arguments import (
    add_sample_arguments,
    config_from_args,
    explain_no_samples,
    reader_options,
)

__all__ = ["ATTACK_PROTOCOLS", "add_attack_commands", "add_attack_protocol_argument"]

#: ``--attack-protocol``'s choices, the values of :class:`ontrack.attack.AttackProtocol`
#: (spelled out so that building the parser imports no torch; a test holds them equal).
ATTACK_PROTOCOLS: tuple[str, ...] = ("faithful", "paper", "s-attack")


def add_attack_protocol_argument(
    parser: argparse.ArgumentParser, help_text: str, default: str | None = "faithful"
) -> None:
    """Add ``--attack-protocol`` (``default``: ``faithful``) to ``parser`` with ``help_text``."""
    parser.add_argument(
        "--attack-protocol", choices=ATTACK_PROTOCOLS, default=default, help=help_text
    )


def _export(args: argparse.Namespace) -> int:
    from ontrack.attack import parse_variants
    from ontrack.attack.export import export_attacked_scenes
    from ontrack.data.cache import CacheError

    try:
        result = export_attacked_scenes(
            args.source,
            args.out,
            parse_variants(args.variants, args.attack_protocol),
            protocol=args.attack_protocol,
            speed_correction=args.speed_correction or None,
            config=config_from_args(args),
            source_format=args.format,
            options=reader_options(args),
            format=args.export_format,
            limit=args.limit,
            progress=None if not args.json else False,
        )
    except (FileExistsError, FileNotFoundError, ValueError, CacheError) as exc:
        print(f"ontrack attack export: error: {exc}", file=sys.stderr)
        explain_no_samples(exc, args)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), sort_keys=True))
        return 0
    print(
        f"{result.samples} samples x {result.variants} variants = {result.files} scenes "
        f"-> {result.out} ({result.throughput:.2f} samples x variants / s)"
    )
    for reason, n in result.skipped.items():
        print(f"  skipped {reason}: {n}")
    if result.speed_corrected:
        print(f"  speed-corrected targets: {result.speed_corrected}")
    return 0


def add_attack_commands(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``attack`` command group (``attack export``)."""
    attack = commands.add_parser("attack", help="scene attack: export attacked scenes")
    sub = attack.add_subparsers(dest="attack_command", required=True, metavar="SUBCOMMAND")
    e = sub.add_parser(
        "export",
        help="write one attacked scene file per (sample, variant) and a manifest",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("source", help="a raw data path or synthetic:N[:SEED] (not a cache)")
    e.add_argument("--out", required=True, help="directory to create (never overwritten)")
    e.add_argument(
        "--variants",
        default="all",
        help="'all' (default: the protocol's variants, the 18 of Table II or the 54 of "
        "s-attack), KIND (every power of the protocol) or KIND:POWER items, comma-separated, "
        "e.g. smooth_turn:2,ripple_road:-1",
    )
    add_attack_protocol_argument(
        e,
        "what is warped: faithful (default: densified boundary, headings and velocities "
        "through the warp), paper (positions only, area vertices only) or s-attack (the "
        "faithful warp with the speed correction always on, powers -9..9 except 0)",
    )
    e.add_argument(
        "--speed-correction",
        action="store_true",
        help="slow each target down to the bent road's feasible speed (as evaluate "
        "--speed-correction; always on with s-attack); the scale is in the manifest",
    )
    e.add_argument(
        "--export-format",
        choices=("auto", "scenarionet", "av2"),
        default="auto",
        help="scene files: auto (default: Argoverse 2 for Argoverse 2 sources, ScenarioNet "
        "otherwise), scenarionet or av2",
    )
    e.add_argument("--limit", type=int, help="export only the first N samples")
    e.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_sample_arguments(e)
    e.set_defaults(handler=_export)
