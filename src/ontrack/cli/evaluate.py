"""The ``evaluate`` command of the ``ontrack`` command line.

``ontrack evaluate CKPT --data SOURCE --out DIR`` runs a checkpoint over a source;
``ontrack evaluate --predictions FILE --data SOURCE --out DIR`` scores predictions made
elsewhere. Both write an evaluation directory (see
:mod:`ontrack.formats.evaluation.files`) and print a table of the metrics with their 95% bootstrap
intervals and the counts of everything that was
not scored. Building the parser imports nothing heavy; the handler imports what it needs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ontrack.cli.attack import add_attack_protocol_argument

if TYPE_CHECKING:
    from ontrack.evaluate.options import EvaluationOptions
    from ontrack.formats.evaluation.summary import Summary
    from ontrack.formats.intervals import Interval

__all__ = ["add_evaluation_commands", "print_attack_summary", "print_summary"]

_EPILOG = """\
examples:
  ontrack evaluate runs/base/checkpoints/last.ckpt --data synthetic:500:7 --out evals/base
  ontrack evaluate last.ckpt --data ../shared/data --out evals/real --batch-size 32
  ontrack evaluate last.ckpt --data cache/<key> --out evals/ddp --devices 2 --strategy ddp
  ontrack evaluate last.ckpt --data cache/<key> --out evals/test --split test
  ontrack evaluate last.ckpt --data synthetic:500:100003 --out evals/attacked --attack all
  ontrack evaluate last.ckpt --data ../shared/data --out evals/bent \\
      --attack smooth_turn:2,ripple_road:-1 --speed-correction
  ontrack evaluate last.ckpt --data ../shared/data --out evals/s-attack \\
      --attack all --attack-protocol s-attack
  ontrack evaluate --predictions submission.parquet --data ../shared/data --out evals/theirs
  ontrack evaluate --predictions nuscenes.json --data ../shared/data/nuscenes-prediction-samples \\
      --out evals/nuscenes --strict

prediction files (world frame): the Argoverse 2 submission Parquet (scenario_id, track_id,
probability, predicted_trajectory_x, predicted_trajectory_y; one row per mode; optional
sample_id for windows of logs) or the nuScenes prediction-challenge JSON (instance, sample,
prediction (M, T, 2), probabilities). T is the samples' future length (60 at 10 Hz) or a
divisor of it (nuScenes' 12 points at 2 Hz are scored on ground-truth steps 5, 10, ..., 60).
Write the samples to predict with: ontrack data export SOURCE --out samples.parquet
A checkpoint's samples are cut with its own training sample settings (stored in it): the sample
settings below apply to --predictions; given with a checkpoint each must equal the checkpoint's,
and a prepared cache must have been prepared with them (an error names the field otherwise).

scene attack (--attack, checkpoints only): the model predicts on the original scenes and on
every requested variant in one pass over the data; per_sample.parquet gets one row per sample
and variant (attack_kind, attack_power), summary.json an "attack" object (Offroad and every
metric per variant, per kind and overall, worst-case SOR / HOR over powers per sample), and
attacked_predictions.parquet the predictions on the bent scenes. Prediction files are scored on
the original scenes only, so --attack with --predictions is an error.
"""


def print_summary(summary: Summary, out: str) -> None:
    """Print the metrics table and the counts of an evaluation with rich."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    counts = summary.counts
    table = Table(
        title=f"{summary.name}: {counts.predictions_matched} of {counts.samples} "
        f"samples scored ({out})"
    )
    table.add_column("metric")
    table.add_column("mean", justify="right")
    table.add_column("95% interval", justify="right")
    table.add_column("samples", justify="right")

    def num(value: Any) -> str:
        return "n/a" if value is None or value != value else f"{value:.4f}"

    for name, m in summary.metrics.items():
        table.add_row(name, num(m.estimate), f"{num(m.low)} - {num(m.high)}", str(m.count))
    console.print(table)
    for side, n in counts.not_in_split.items():
        console.print(f"not in split: {side}: {n}")
    split = summary.settings.split.detail
    if split is not None and split.note:
        console.print(f"note: {split.note}")
    reasons = {
        "samples_without_prediction": counts.samples_without_prediction,
        "predictions_without_sample": counts.predictions_without_sample,
        "malformed": counts.malformed,
        "skipped": counts.skipped,
        "map_undefined": counts.map_undefined,
    }
    for key, by_reason in reasons.items():
        for reason, n in by_reason.items():
            console.print(f"{key.replace('_', ' ')}: {reason}: {n}")
    if counts.normalised_probabilities:
        console.print(f"normalised probabilities: {counts.normalised_probabilities}")
    if len(counts.mode_counts) > 1:
        console.print(f"mode counts differ across samples: {dict(counts.mode_counts)}")
    for message in summary.problems[:5]:
        console.print(f"  {message}", markup=False)
    timing = summary.timing
    if timing.samples_per_second:
        console.print(f"{timing.seconds:.1f} s, {timing.samples_per_second:.1f} samples/s")


def _run(args: argparse.Namespace) -> int:
    def fail(message: str) -> int:
        print(f"ontrack evaluate: error: {message}", file=sys.stderr)
        return 2

    if (args.checkpoint is None) == (args.predictions is None):
        return fail("give either a checkpoint (CKPT) or --predictions FILE, not both or neither")
    from ontrack.data.cache import CacheError
    from ontrack.formats.predictions.reading import PredictionFileError
    from ontrack.io import OutputExistsError

    try:
        options = _options(args)
        problem = _checkpoint_unavailable(args)
        if problem is not None:
            return fail(problem)
        summary = _evaluate(args, options)
    except (
        FileNotFoundError,
        OutputExistsError,
        PredictionFileError,
        CacheError,
        ValueError,
    ) as exc:
        return fail(str(exc))
    if summary is None:  # a non-zero rank of a DDP launch: rank 0 reports
        return 0
    if args.json:
        import json

        from ontrack.io import to_jsonable

        print(json.dumps(to_jsonable(summary.to_dict()), sort_keys=True))
    else:
        print_summary(summary, args.out)
        if summary.attack is not None:
            print_attack_summary(summary)
    return 0


def _options(args: argparse.Namespace) -> EvaluationOptions:
    """The evaluation's options from the flags.

    Raises:
        ValueError: for a value out of range or a bad ``--attack`` spec (naming the flag).
    """
    from ontrack.attack import parse_variants
    from ontrack.cli.sample_arguments import reader_options
    from ontrack.evaluate.options import EvaluationOptions

    return EvaluationOptions(
        name=args.name,
        limit=args.limit,
        batch_size=args.batch_size,
        strict=args.strict,
        progress=not args.json,
        sample_settings=_given_sample_settings(args),
        source_format=args.format,
        reader_options=reader_options(args),
        device=args.device,
        devices=args.devices,
        num_nodes=args.num_nodes,
        strategy=args.strategy,
        num_workers=args.workers,
        split=args.split,
        attack=parse_variants(args.attack, args.attack_protocol),
        speed_correction=args.speed_correction,
        attack_protocol=args.attack_protocol,
    )


def _checkpoint_unavailable(args: argparse.Namespace) -> str | None:
    """Why a checkpoint cannot be evaluated here (no CUDA device, no Lightning), or None."""
    if args.checkpoint is None:
        return None
    if args.device in ("cuda", "gpu"):
        import torch

        if not torch.cuda.is_available():
            return f"--device {args.device}: no CUDA device is available here (use cpu)"
    try:
        import lightning  # noqa: F401
    except ImportError:
        return 'evaluating a checkpoint needs the train extra: pip install "ontrack[train]"'
    return None


def _evaluate(args: argparse.Namespace, options: EvaluationOptions) -> Summary | None:
    if args.predictions is not None:
        from ontrack.evaluate.run import evaluate_predictions

        return evaluate_predictions(args.predictions, args.data, args.out, options)
    from ontrack.evaluate.run import evaluate_checkpoint

    return evaluate_checkpoint(args.checkpoint, args.data, args.out, options)


def _given_sample_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The sample settings given on the command line (a checkpoint checks them)."""
    from dataclasses import fields

    from ontrack.data.samples import SampleConfig

    given = {f.name: getattr(args, f.name, None) for f in fields(SampleConfig)}
    return {k: v for k, v in given.items() if v is not None}


def print_attack_summary(summary: Summary) -> None:
    """Print the scene-attack part of a summary: Offroad per variant and kind, SOR / HOR (%).

    SOR / HOR are the per-sample worst case over powers (of each kind, and over every variant)
    of the columns the summary names (the most probable mode's SOR / HOR).
    """
    from rich.console import Console
    from rich.table import Table

    attack = summary.attack
    if attack is None:
        raise ValueError(f"{summary.name}: no scene-attack results in its summary")
    original = summary.metrics["offroad"].estimate
    protocol = summary.settings.attack_protocol or "faithful"
    table = Table(
        title=f"scene attack ({protocol} protocol): {attack.counts.variants} variants, "
        f"{attack.counts.attacked_rows} attacked rows, "
        f"{attack.counts.speed_corrected} speed-corrected "
        f"(Offroad on the original scenes: {original:.4f})"
    )
    for column in ("variant", "Offroad", "95% interval", "SOR %", "HOR %"):
        table.add_column(column, justify="left" if column == "variant" else "right")

    def add(label: str, block: Mapping[str, Interval], sor: str = "", hor: str = "") -> None:
        off = block["offroad"]
        table.add_row(label, f"{off.estimate:.4f}", f"{off.low:.4f} - {off.high:.4f}", sor, hor)

    def percent(iv: Interval) -> str:
        return f"{100 * iv.estimate:.2f}"

    for label, block in attack.metrics.per_variant.items():
        add(label, block)
    for kind, block in attack.metrics.per_kind.items():
        add(
            f"{kind} (all powers; SOR / HOR: worst case)",
            block,
            percent(attack.sor.per_kind[kind]),
            percent(attack.hor.per_kind[kind]),
        )
    add(
        "attacked (all variants)",
        attack.metrics.overall,
        percent(attack.sor.all),
        percent(attack.hor.all),
    )
    Console().print(table)


def add_evaluation_commands(subparsers: Any) -> None:
    """Register ``evaluate`` on an ``argparse`` subparsers object (no heavy imports)."""
    from ontrack.cli.sample_arguments import add_sample_arguments

    p = subparsers.add_parser(
        "evaluate",
        help="score a checkpoint or a predictions file on a data source",
        description="Score a checkpoint (CKPT) or predictions made elsewhere (--predictions) on "
        "the samples of a data source. Writes per_sample.parquet, summary.json and "
        "predictions.parquet (the predictions scored) into a new --out directory and prints "
        "every metric with its 95% bootstrap interval and the counts of everything not scored.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("checkpoint", nargs="?", help="a checkpoint of ontrack train (.ckpt)")
    p.add_argument("--predictions", help="score this file instead (.parquet or .json)")
    p.add_argument(
        "--data", required=True, help="data path, a cache directory, or synthetic:N[:SEED]"
    )
    p.add_argument("--out", required=True, help="new evaluation directory (never overwritten)")
    p.add_argument("--batch-size", type=int, default=64, help="samples per batch (default 64)")
    p.add_argument(
        "--device",
        default="cpu",
        choices=("cpu", "cuda", "gpu", "mps", "auto"),
        help="cpu, gpu (cuda), mps or auto (checkpoints)",
    )
    p.add_argument("--devices", type=int, default=1, help="processes per node (checkpoints)")
    p.add_argument("--num-nodes", type=int, default=1, help="nodes (checkpoints)")
    p.add_argument("--strategy", default="auto", help="Lightning strategy, e.g. ddp")
    p.add_argument("--workers", type=int, default=0, help="DataLoader workers (checkpoints)")
    p.add_argument("--limit", type=int, help="evaluate only the first N samples")
    p.add_argument("--name", help="name of the evaluation (default: the --out directory name)")
    p.add_argument(
        "--strict",
        action="store_true",
        help="any unmatched or malformed row, or probabilities not summing to 1, is an error",
    )
    p.add_argument(
        "--attack",
        metavar="VARIANTS",
        help="also evaluate scene-attack variants (checkpoints only): 'all' (the paper's 18 "
        "Table II variants; 54 with --attack-protocol s-attack), KIND (every power of the "
        "protocol) or KIND:POWER items, comma-separated, e.g. "
        "smooth_turn:2,ripple_road:-1; kinds: smooth_turn, double_turn, ripple_road",
    )
    p.add_argument(
        "--speed-correction",
        action="store_true",
        help="with --attack: slow each target's history down to the bent road's feasible "
        "speed sqrt(0.7 g R_min) (the corrected rows are counted in the summary)",
    )
    add_attack_protocol_argument(
        p,
        "with --attack: what is warped. faithful (default): the whole scene, densified, "
        "headings, velocities, ground truth and centrelines through the warp; paper: as the "
        "paper's released code, positions of histories, map polylines and area vertices only; "
        "s-attack: the original Scene Attack benchmark, the faithful warp with the speed "
        "correction always on, 'all' meaning powers -9..9 except 0 (54 variants), Table II "
        "the per-scene worst case over powers of SOR / HOR of the most probable mode "
        "(recorded in summary.json and shown with Table II)",
    )
    p.add_argument(
        "--split",
        choices=("all", "train", "val", "test"),
        default="all",
        help="checkpoints: score only the samples on this side of the run's own training split "
        "(its data.val_fraction, data.test_fraction and data.split_seed, read from the "
        "checkpoint; test needs a run trained with data.test_fraction > 0); the others are "
        "counted as not_in_split. Default all: every sample of --data",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_sample_arguments(p)
    p.set_defaults(handler=_run)
