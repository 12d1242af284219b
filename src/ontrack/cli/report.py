"""The ``report``, ``plot``, ``sweep`` and ``study`` commands of the ``ontrack`` command line.

Wire them into a parser with :func:`add_report_commands`; building the parsers imports nothing
heavy (numpy, matplotlib, torch and the training stack are imported by the handlers). Every
handler returns an exit code: 0 on success, 2 for bad input (a message naming the file, column
or option on stderr). No command overwrites an existing file or directory.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any

__all__ = ["add_report_commands", "main_for_tests"]

_REPORT_EPILOG = """\
examples:
  ontrack report evals/base evals/offroad                 # baseline: the first directory
  ontrack report evals/* --baseline AutoBots --paper nuscenes
  ontrack report evals/* --out report.md                  # also --format csv / tex
  ontrack report evals/attacked/* --attack-detail kind    # Table II per attack kind
"""

_PLOT_EPILOG = """\
examples:
  ontrack plot evals/base evals/offroad --worst offroad --count 3 --out worst.png
  ontrack plot evals/base --sample-id 'scene-0103_aa/bb@4' --out one.pdf
  ontrack plot curve sweep/evaluations/* --out curve.svg     # Offroad and minADE vs alpha
  ontrack plot evals/attacked --worst offroad --attack smooth_turn:3 --out bent.png
      # original and attacked scene side by side (needs ontrack evaluate CKPT --attack)
"""

_SWEEP_EPILOG = """\
examples:
  ontrack sweep --alphas 0 0.01 0.03 0.1 --test synthetic:500:100003 --out sweep/ \\
      model=autobots_tiny trainer.max_steps=600
  ontrack sweep --alphas 0 0.03 --test cache/<key> --out sweep/ --jobs 2 data=cache ...
  (rerun the same command to resume: finished runs and evaluations are kept)
"""


def _error(command: str, exc: BaseException) -> int:
    print(f"ontrack {command}: error: {exc}", file=sys.stderr)
    return 2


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
        return _error("report", exc)
    return 0


def _plot(args: argparse.Namespace) -> int:
    from ontrack.formats.evaluation.reading import EvaluationFormatError, load_evaluation
    from ontrack.viz.plots import plot_curve, plot_scenes

    try:
        out = Path(args.out)
        if out.exists():
            raise FileExistsError(f"--out {out}: already exists; choose a new file")
        dirs = list(args.directories)
        if dirs and dirs[0] == "curve":
            evaluations = [load_evaluation(d) for d in dirs[1:]]
            if not evaluations:
                raise ValueError("plot curve: expected evaluation directories after 'curve'")
            plot_curve(evaluations, out)
        else:
            if not dirs:
                raise ValueError("plot: expected at least one evaluation directory")
            evaluations = [load_evaluation(d) for d in dirs]
            attack = None
            if args.attack is not None:
                from ontrack.attack import parse_variants

                variants = parse_variants(args.attack)
                if len(variants) != 1:
                    raise ValueError(
                        f"--attack {args.attack!r}: expected one KIND:POWER, e.g. smooth_turn:2"
                    )
                attack = (variants[0].kind, variants[0].power)
            plot_scenes(
                evaluations,
                out,
                sample_ids=args.sample_id,
                worst=args.worst,
                count=args.count,
                of=args.of,
                attack=attack,
            )
        print(f"figure written to {out}")
    except (EvaluationFormatError, FileExistsError, FileNotFoundError, ValueError) as exc:
        return _error("plot", exc)
    return 0


def _sweep(args: argparse.Namespace) -> int:
    import importlib.util

    if importlib.util.find_spec("omegaconf") is None:  # it comes with Hydra, the train extra
        return _error("sweep", ImportError('needs the train extra: pip install "ontrack[train]"'))
    from ontrack.studies.spec import run_spec, spec_yaml, sweep_spec

    try:
        spec = sweep_spec(
            args.alphas,
            test_source=args.test,
            out=args.out.resolve(),
            aux=args.aux,
            shared=args.overrides,
            seeds=args.seeds,
        )
        if args.print_spec:
            print(spec_yaml(spec), end="")
            return 0
        run_spec(
            spec,
            args.out,
            jobs=args.jobs,
            batch_size=args.batch_size,
            device=args.device,
            limit=args.limit,
        )
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        return _error("sweep", exc)
    return 0


_STUDY_EPILOG = """\
examples:
  ontrack study docs/experiments/table1_synthetic.yaml --out studies/table1 --jobs 2
  ontrack study docs/experiments/table2_synthetic.yaml --out studies/table2 --seeds 0,1,2,3
  ontrack study docs/experiments/alpha_curve_synthetic.yaml --out studies/alpha --jobs 2
  (rerun the same command to resume: finished runs and evaluations are kept; copy finished
  runs/<slug>-s<K>/ directories into a new --out to adopt them)
"""


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, e.g. 0,1,2; got {text!r}"
        ) from None
    if not seeds:
        raise argparse.ArgumentTypeError("expected at least one seed, e.g. 0,1,2")
    return seeds


def _study(args: argparse.Namespace) -> int:
    import importlib.util

    if importlib.util.find_spec("omegaconf") is None:  # it comes with Hydra, the train extra
        return _error("study", ImportError('needs the train extra: pip install "ontrack[train]"'))
    from ontrack.studies.spec import load_spec, run_spec

    try:
        spec = load_spec(args.spec, out=args.out.resolve(), seeds=args.seeds)
        run_spec(
            spec,
            args.out,
            jobs=args.jobs,
            batch_size=args.batch_size,
            device=args.device,
            limit=args.limit,
        )
    except (ValueError, FileExistsError, FileNotFoundError) as exc:  # StudyError included
        return _error("study", exc)
    return 0


def add_report_commands(subparsers: Any) -> None:
    """Register ``report``, ``plot``, ``sweep`` and ``study`` on an ``argparse`` subparsers."""
    from ontrack.cli.data import add_read_cache_arguments

    fmt = argparse.RawDescriptionHelpFormatter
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
        formatter_class=fmt,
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

    plot = subparsers.add_parser(
        "plot",
        help="draw predicted modes in their scenes, or the loss-weight curve",
        description=(
            "`ontrack plot DIR... --out FILE` draws chosen samples (one row each) with the modes "
            "of every evaluation (one panel each): drivable area, centrelines with their "
            "direction, the target's history and ground truth, modes coloured by probability, "
            "off-road points marked. `ontrack plot curve DIR... --out FILE` draws Offroad and "
            "minADE against the offroad weight alpha of each evaluated checkpoint. The format "
            "follows the extension (.png, .svg, .pdf)."
        ),
        epilog=_PLOT_EPILOG,
        formatter_class=fmt,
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
    add_read_cache_arguments(plot)  # the scenes are read from the evaluated source
    plot.set_defaults(handler=_plot)

    sweep = subparsers.add_parser(
        "sweep",
        help="the loss-weight study: train one run per alpha, evaluate, report, curve",
        description=(
            "Train one run per weight alpha of the --aux loss with the same budget and "
            "settings (alpha 0: no auxiliary loss), evaluate each final checkpoint on the same "
            "held-out source, and write OUT/report.md and OUT/curve.png. It is the experiment "
            "spec that --print-spec prints, run as 'ontrack study' runs it (runs "
            "OUT/runs/alpha-A-sK/). Rerunning resumes: finished runs are not retrained, "
            "finished evaluations are kept."
        ),
        epilog=_SWEEP_EPILOG,
        formatter_class=fmt,
    )
    sweep.add_argument(
        "--alphas",
        type=float,
        nargs="+",
        required=True,
        help="weights alpha of the --aux loss (0: the baseline without it)",
    )
    sweep.add_argument("--test", required=True, help="held-out evaluation source")
    sweep.add_argument("--out", type=Path, required=True, help="sweep directory")
    sweep.add_argument(
        "--aux",
        default="offroad",
        choices=("offroad", "direction", "diversity", "all"),
        help="auxiliary loss whose weight alpha sweeps",
    )
    sweep.add_argument("--jobs", type=int, default=1, help="training processes at once")
    sweep.add_argument("--batch-size", type=int, default=64, help="evaluation batch size")
    sweep.add_argument("--device", default="cpu", help="evaluation device")
    sweep.add_argument("--limit", type=int, help="evaluate only the first samples of --test")
    sweep.add_argument(
        "--seeds",
        type=_seeds,
        default=[0],
        metavar="K,K,...",
        help="training seeds of every alpha (default 0; several give intervals across seeds)",
    )
    sweep.add_argument(
        "--print-spec",
        action="store_true",
        help="print the sweep as an experiment spec (YAML for 'ontrack study') and exit",
    )
    sweep.add_argument(
        "overrides", nargs="*", help="training overrides key=value shared by every run"
    )
    sweep.set_defaults(handler=_sweep)

    study = subparsers.add_parser(
        "study",
        help="run an experiment spec (YAML): every row x training seed, evaluate, report",
        description=(
            "Train every run of an experiment spec (docs/experiments/*.yaml) once per training "
            "seed, evaluate each final checkpoint on the spec's held-out source (with the scene "
            "attack when the spec asks), and write OUT/report.md and OUT/report.csv: per row "
            "the mean across seeds with its Student-t 95% interval, and the change against "
            "the row's baseline as the mean of the per-seed paired changes (interval across "
            "seeds) and as a paired bootstrap over (seed, sample) pairs; the spec's acceptance "
            "checks as PASS / FAIL; OUT/curve.png when the spec has a curve. Rerunning resumes."
        ),
        epilog=_STUDY_EPILOG,
        formatter_class=fmt,
    )
    study.add_argument("spec", type=Path, help="the experiment spec (YAML)")
    study.add_argument("--out", type=Path, required=True, help="study directory")
    study.add_argument("--jobs", type=int, default=1, help="training processes at once")
    study.add_argument(
        "--seeds", type=_seeds, help="training seeds, comma-separated (default: the spec's)"
    )
    study.add_argument("--batch-size", type=int, default=64, help="evaluation batch size")
    study.add_argument("--device", default="cpu", help="evaluation device")
    study.add_argument(
        "--limit", type=int, help="evaluate only the first samples of the test source"
    )
    study.set_defaults(handler=_study)


def main_for_tests(argv: list[str]) -> int:
    """Parse ``argv`` (starting with the command name) and run its handler."""
    parser = argparse.ArgumentParser(prog="ontrack")
    add_report_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    code: int = args.handler(args)
    return code
