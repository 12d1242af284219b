"""The ``plot`` command of the ``ontrack`` command line: scene figures and the loss-weight curve.

Wire it into a parser with :func:`add_plot_commands`; building the parser imports nothing heavy
(numpy, matplotlib and torch are imported by the handler). The handler returns an exit code: 0
on success, 2 for bad input (a message naming the file, column or option on stderr). It never
overwrites an existing file.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ontrack.cli._errors import usage_error
from ontrack.cli.sample_arguments import add_read_cache_arguments

__all__ = ["add_plot_commands"]

_PLOT_EPILOG = """\
examples:
  ontrack plot evals/base evals/offroad --worst offroad --count 3 --out worst.png
  ontrack plot evals/base --sample-id 'scene-0103_aa/bb@4' --out one.pdf --radius 40
  ontrack plot curve sweep/evaluations/* --out curve.svg     # Offroad and minADE vs alpha
  ontrack plot evals/attacked --worst offroad --attack smooth_turn:3 --out bent.png
      # original and attacked scene side by side (needs ontrack evaluate CKPT --attack)
"""


def _attack_variant(text: str | None) -> tuple[str, float] | None:
    """``--attack KIND:POWER`` as ``(kind, power)`` (None when not given)."""
    if text is None:
        return None
    from ontrack.attack import parse_variants

    variants = parse_variants(text)
    if len(variants) != 1:
        raise ValueError(f"--attack {text!r}: expected one KIND:POWER, e.g. smooth_turn:2")
    return variants[0].kind, variants[0].power


def _plot(args: argparse.Namespace) -> int:
    from ontrack.formats.evaluation.reading import EvaluationFormatError, load_evaluation

    try:
        out = Path(args.out)
        if out.exists():
            raise FileExistsError(f"--out {out}: already exists; choose a new file")
        dirs = list(args.directories)
        if dirs and dirs[0] == "curve":
            evaluations = [load_evaluation(d) for d in dirs[1:]]
            if not evaluations:
                raise ValueError("plot curve: expected evaluation directories after 'curve'")
            from ontrack.viz.curves import plot_curve  # (scipy's intervals: curves only)

            plot_curve(evaluations, out)
        else:
            if not dirs:
                raise ValueError("plot: expected at least one evaluation directory")
            from ontrack.viz.plots import plot_scenes

            evaluations = [load_evaluation(d) for d in dirs]
            plot_scenes(
                evaluations,
                out,
                sample_ids=args.sample_id,
                worst=args.worst,
                count=args.count,
                of=args.of,
                attack=_attack_variant(args.attack),
                radius=args.radius,
            )
        print(f"figure written to {out}")
    except (EvaluationFormatError, FileExistsError, FileNotFoundError, ValueError) as exc:
        return usage_error("plot", exc)
    return 0


def add_plot_commands(subparsers: Any) -> None:
    """Register ``plot`` on an ``argparse`` subparsers object."""
    plot = subparsers.add_parser(
        "plot",
        help="draw predicted modes in their scenes, or the loss-weight curve",
        description=(
            "`ontrack plot DIR... --out FILE` draws chosen samples (one row each) with the modes "
            "of every evaluation (one panel each): drivable area, centrelines with their "
            "direction, the target's history and ground truth, modes coloured by probability, "
            "off-road points marked; each row is zoomed to what it shows (or --radius). "
            "`ontrack plot curve DIR... --out FILE` draws Offroad and "
            "minADE against the offroad weight alpha of each evaluated checkpoint. The format "
            "follows the extension (.png, .svg, .pdf)."
        ),
        epilog=_PLOT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    plot.add_argument("directories", nargs="+", help="evaluation directories (or: curve DIR...)")
    plot.add_argument("--out", required=True, help="new image file (.png, .svg or .pdf)")
    plot.add_argument("--sample-id", action="append", help="a sample to draw (repeat for several)")
    plot.add_argument(
        "--worst",
        choices=("offroad", "direction", "min_ade"),
        help="draw the samples with the largest value of this metric",
    )
    plot.add_argument("--count", type=int, default=3, help="how many --worst samples")
    plot.add_argument(
        "--of", help="the evaluation --worst ranks by (name or directory; default: the first)"
    )
    plot.add_argument(
        "--attack",
        metavar="KIND:POWER",
        help="draw this scene-attack variant next to each original panel, with the modes the "
        "model predicted on it (evaluations made with ontrack evaluate CKPT --attack)",
    )
    plot.add_argument(
        "--radius",
        type=float,
        metavar="METRES",
        help="show METRES around the target in every panel (default: zoom each row to the "
        "target's history and future and the modes drawn, plus a margin)",
    )
    add_read_cache_arguments(plot)  # the scenes are read from the evaluated source
    plot.set_defaults(handler=_plot)
