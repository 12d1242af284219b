"""The ``sweep`` and ``study`` commands of the ``ontrack`` command line: train, evaluate, report.

``sweep`` trains one run per loss weight alpha; ``study`` runs an experiment spec (YAML) once per
training seed. Wire them into a parser with :func:`add_sweep_command` and
:func:`add_study_command`; building the parsers imports nothing heavy (the handlers import the
training stack). Every handler returns an exit code: 0 on success, 2 for bad input (a message
on stderr). Rerunning either command resumes: finished runs and evaluations are kept.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ontrack.cli._errors import usage_error
from ontrack.cli.attack import add_attack_protocol_argument

if TYPE_CHECKING:
    from ontrack.studies.spec import ExperimentSpec

__all__ = ["add_study_command", "add_sweep_command"]

_SWEEP_EPILOG = """\
examples:
  ontrack sweep --alphas 0 0.01 0.03 0.1 --test synthetic:500:100003 --out sweep/ \\
      model=autobots_tiny trainer.max_steps=600
  ontrack sweep --alphas 0 0.03 --test cache/<key> --out sweep/ --jobs 2 data=cache ...
  (rerun the same command to resume: finished runs and evaluations are kept)
"""

_STUDY_EPILOG = """\
examples:
  ontrack study docs/experiments/table1_synthetic.yaml --out studies/table1 --jobs 2
  ontrack study docs/experiments/table2_synthetic.yaml --out studies/table2 --seeds 0,1,2,3
  ontrack study docs/experiments/alpha_curve_synthetic.yaml --out studies/alpha --jobs 2
  (rerun the same command to resume: finished runs and evaluations are kept; copy finished
  runs/<slug>-s<K>/ directories into a new --out to adopt them)
"""


def _needs_train_extra(command: str) -> int | None:
    import importlib.util

    if importlib.util.find_spec("omegaconf") is None:  # it comes with Hydra, the train extra
        return usage_error(command, 'needs the train extra: pip install "ontrack[train]"')
    return None


def _run_spec(spec: ExperimentSpec, args: argparse.Namespace) -> None:
    """Run ``spec`` in ``args.out`` with the training and evaluation flags of the command."""
    from ontrack.studies.spec import run_spec

    run_spec(
        spec,
        args.out,
        jobs=args.jobs,
        batch_size=args.batch_size,
        device=args.device,
        limit=args.limit,
    )


def _sweep(args: argparse.Namespace) -> int:
    if (refused := _needs_train_extra("sweep")) is not None:
        return refused
    from ontrack.studies.spec import spec_yaml, sweep_spec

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
        _run_spec(spec, args)
    except (ValueError, FileExistsError, FileNotFoundError) as exc:  # StudyError included
        return usage_error("sweep", exc)
    return 0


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
    if (refused := _needs_train_extra("study")) is not None:
        return refused
    from ontrack.studies.spec import load_spec

    try:
        spec = load_spec(
            args.spec,
            out=args.out.resolve(),
            seeds=args.seeds,
            attack_protocol=args.attack_protocol,
        )
        _run_spec(spec, args)
    except (ValueError, FileExistsError, FileNotFoundError) as exc:  # StudyError included
        return usage_error("study", exc)
    return 0


def add_sweep_command(subparsers: Any) -> None:
    """Register ``sweep`` on an ``argparse`` subparsers object."""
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
        formatter_class=argparse.RawDescriptionHelpFormatter,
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


def add_study_command(subparsers: Any) -> None:
    """Register ``study`` on an ``argparse`` subparsers object."""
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
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    study.add_argument("spec", type=Path, help="the experiment spec (YAML)")
    study.add_argument("--out", type=Path, required=True, help="study directory")
    study.add_argument("--jobs", type=int, default=1, help="training processes at once")
    study.add_argument(
        "--seeds", type=_seeds, help="training seeds, comma-separated (default: the spec's)"
    )
    add_attack_protocol_argument(
        study,
        "the scene attack's protocol for a spec with attack (default: the spec's "
        "attack_protocol, else faithful); with the runs of another study copied into a new "
        "--out, the same checkpoints are evaluated under another protocol",
        default=None,
    )
    study.add_argument("--batch-size", type=int, default=64, help="evaluation batch size")
    study.add_argument("--device", default="cpu", help="evaluation device")
    study.add_argument(
        "--limit", type=int, help="evaluate only the first samples of the test source"
    )
    study.set_defaults(handler=_study)
