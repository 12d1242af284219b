"""The ``report`` command of the ``ontrack`` command line: the paper's tables.

Wire it into a parser with :func:`add_report_commands`; building the parser imports nothing
heavy (the handler imports the reporting stack). The handler returns an exit code: 0 on
success, 2 for bad input (a message naming the file, column or option on stderr). It never
overwrites an existing file.
"""

from __future__ import annotations

import argparse
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from ontrack.cli._errors import usage_error

__all__ = ["add_report_commands"]

_REPORT_EPILOG = """\
examples:
  ontrack report evals/base evals/offroad                 # baseline: the first directory
  ontrack report evals/* --baseline AutoBots --paper nuscenes
  ontrack report evals/* --out report.md                  # also --format csv / tex
  ontrack report evals/attacked/* --attack-detail kind    # Table II per attack kind
"""


def _format_of(args: argparse.Namespace) -> str:
    if args.format is not None:
        return str(args.format)
    if args.out is not None:
        suffix = Path(args.out).suffix.lower().lstrip(".")
        if suffix in ("md", "csv", "tex"):
            return suffix
    return "md"


def _report(args: argparse.Namespace) -> int:
    from ontrack.formats.evaluation.reading import EvaluationFormatError, load_evaluation
    from ontrack.io import claim_output_file
    from ontrack.reporting import build_report, print_report, render

    try:
        with ExitStack() as claim:
            publish = (
                None
                if args.out is None
                else claim.enter_context(claim_output_file(args.out, what=f"--out {args.out}"))
            )
            evaluations = [load_evaluation(d) for d in args.directories]
            report = build_report(
                evaluations,
                baseline=args.baseline,
                paper=args.paper,
                attack_detail=args.attack_detail,
                resamples=args.resamples,
                seed=args.seed,
            )
            print_report(report)
            if publish is not None:
                text = render(report, _format_of(args)).encode()  # type: ignore[arg-type]
                publish(lambda f: f.write(text))
                print(f"report written to {args.out}")
    except (EvaluationFormatError, FileExistsError, ValueError) as exc:
        return usage_error("report", exc)
    return 0


def add_report_commands(subparsers: Any) -> None:
    """Register ``report`` on an ``argparse`` subparsers object."""
    rep = subparsers.add_parser(
        "report",
        help="the paper's tables for evaluation directories, with paired intervals",
        description=(
            "Table I (minADE, minFDE, MR, Offroad, Direction, Diversity and readable rates) of "
            "evaluation directories written by `ontrack evaluate`, each one's change against "
            "the baseline in % with a paired bootstrap interval over the samples both "
            "evaluated; Table II (Offroad original / attacked) when they hold attacked rows."
        ),
        epilog=_REPORT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rep.add_argument("directories", nargs="+", help="evaluation directories (ontrack evaluate)")
    rep.add_argument(
        "--baseline", help="name (or directory) of the reference evaluation (default: the first)"
    )
    rep.add_argument(
        "--paper", choices=("nuscenes", "av2"), help="show the paper's numbers side by side"
    )
    rep.add_argument(
        "--format",
        choices=("md", "csv", "tex"),
        help="format of --out (default: from its extension, else md)",
    )
    rep.add_argument("--out", help="also write the report to this new file")
    rep.add_argument(
        "--attack-detail",
        choices=("none", "kind", "power"),
        default="none",
        help="Table II: attacked Offroad per attack kind, or per kind and power",
    )
    rep.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    rep.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    rep.set_defaults(handler=_report)
