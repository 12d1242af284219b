"""Throughput of checkpoint evaluation against the training loop's own validation pass.

``ontrack bench evaluation CKPT --data SOURCE [--batch-size 64] [--repeats 5]``
loads the samples of ``SOURCE`` once (cut with the checkpoint's sample settings), then, on
those same sample objects, with the same batch size, DataLoader settings (collation in the
main process, as the training configs of synthetic and sample data have it) and torch threads,
times

- ``evaluate``: the predict loop of :func:`ontrack.evaluate.evaluate_checkpoint` (model,
  every metric in float64 per sample, per-mode values, world-frame predictions, the rows as
  Arrow tables), and
- ``validate``: ``Trainer.validate`` of the training module (model, model loss, auxiliary
  terms, every metric in float32 accumulated by torchmetrics, the manoeuvre coverage, and the
  epoch-end computation of the results),

alternating the order of the two in each repeat (E V, V E, ...), after one warm-up run of each
on the first two batches (kernel loading, allocator, first-call costs) that is not counted. It
prints samples/s of each as the median over ``--repeats`` with the range (min-max), and the
ratio evaluate / validate of each repeat (median and range): two passes run back to back
share the machine's state, so on a shared machine their ratio is steadier than either rate.
It also times the per-batch work of the two loops alternately on the same batches
(``evaluate``: ``EvaluationModule.predict_step``; ``validate``: the work of
``validation_step``: model, training objective, metric and coverage updates, without
Lightning's logging, which favours validation), which cancels most of the remaining noise, and
one whole ``evaluate_checkpoint`` call as a user runs it (reading the source, the loop, the
bootstrap intervals; writing the files excluded). Needs ``ontrack[train]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ontrack.formats.evaluation.summary import Summary, Timing

__all__ = ["main", "measure"]


def _spread(seconds: Sequence[float], n: int) -> dict[str, float]:
    """Samples/s of ``n`` samples over repeated timings: median, min and max."""
    rates = [n / s for s in seconds]
    return {"median": statistics.median(rates), "min": min(rates), "max": max(rates)}


def measure(
    checkpoint: str, data: str, *, batch_size: int = 64, repeats: int = 5, limit: int | None = None
) -> dict[str, Any]:
    """Run the comparison (module docs); returns the figures."""
    import warnings

    import torch
    from torch.utils.data import DataLoader

    from ontrack.data.samples import collate_samples
    from ontrack.data.sources import is_cache_dir, load_samples
    from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint
    from ontrack.training.checkpoint_model import Checkpoint
    from ontrack.training.datamodule import SampleListDataset
    from ontrack.training.notices import ignore_known_warnings
    from ontrack.training.run import build_module
    from ontrack.training.schema import parse_settings
    from ontrack.training.trainer import bare_cpu_trainer

    trained = Checkpoint.load(checkpoint)
    module = build_module(parse_settings(trained.run_config), trained.run_config)
    module.model.load_state_dict(trained.model.state_dict())
    t0 = time.perf_counter()
    loaded = load_samples(data, None if is_cache_dir(data) else trained.sample, limit=limit)
    load_seconds = time.perf_counter() - t0
    samples = loaded.samples
    n = len(samples)

    def loader(count: int) -> DataLoader[Any]:
        return DataLoader(
            SampleListDataset(samples[:count]),
            batch_size=batch_size,
            collate_fn=partial(collate_samples, dtype=torch.float32),
        )

    with tempfile.TemporaryDirectory() as tmp:
        runs = iter(range(2 * repeats + 2))

        def run_evaluate(count: int) -> float:
            options = EvaluationOptions(batch_size=batch_size, limit=count)
            out = Path(tmp) / f"e{next(runs)}"
            timing = _timing(evaluate_checkpoint(trained, data, out, options, loaded=loaded))
            return float(timing.predict_seconds or 0.0)

        def run_validate(count: int) -> float:
            data_loader = loader(count)
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                ignore_known_warnings()
                bare_cpu_trainer().validate(module, dataloaders=data_loader, verbose=False)
            return time.perf_counter() - t0

        warm = min(n, 2 * batch_size)  # not counted: kernels, allocator, first calls
        evaluate, validate = _alternate(run_evaluate, run_validate, n, warm, repeats)
        options = EvaluationOptions(batch_size=batch_size, limit=limit)
        whole = _timing(evaluate_checkpoint(checkpoint, data, Path(tmp) / "whole", options))
    per_batch = _interleaved(module, samples, batch_size, repeats)
    ratios = [v / e for e, v in zip(evaluate, validate, strict=True)]  # rate_E / rate_V
    return {
        **per_batch,
        "data": data,
        "samples": n,
        "batch_size": batch_size,
        "repeats": repeats,
        "threads": torch.get_num_threads(),
        "load_seconds": load_seconds,
        "evaluate_samples_per_second": _spread(evaluate, n),
        "validate_samples_per_second": _spread(validate, n),
        "evaluate_over_validate": {
            "median": statistics.median(ratios),
            "min": min(ratios),
            "max": max(ratios),
        },
        "whole_evaluate_samples_per_second": whole.samples_per_second,
        "whole_evaluate_seconds": whole.seconds,
        "evaluate_runs": evaluate,
        "validate_runs": validate,
    }


def _alternate(
    first: Callable[[int], float],
    second: Callable[[int], float],
    count: int,
    warm: int,
    repeats: int,
) -> tuple[list[float], list[float]]:
    """Seconds of ``repeats`` passes of each over ``count`` samples, in alternating order.

    The order swaps every repeat (``first second``, ``second first``, ...), after one uncounted
    warm-up of each on ``warm`` samples.
    """
    first(warm)
    second(warm)
    times: tuple[list[float], list[float]] = ([], [])
    passes = [(first, times[0]), (second, times[1])]
    for k in range(repeats):
        for run, seconds in passes if k % 2 == 0 else passes[::-1]:
            seconds.append(run(count))
    return times


def _timing(summary: Summary | None) -> Timing:
    """The timing of an evaluation of this process (the benchmark runs one process)."""
    if summary is None:
        raise RuntimeError("ontrack bench evaluation: runs in one process, not under DDP")
    return summary.timing


def _interleaved(
    module: Any, samples: Sequence[Any], batch_size: int, repeats: int
) -> dict[str, Any]:
    """Samples/s of the two loops' per-batch work, alternating batch by batch (median, range)."""
    import torch

    from ontrack.data.samples import collate_samples
    from ontrack.evaluate.checkpoint import EvaluationModule, indexed_samples, predict_collate

    indexed = indexed_samples(samples)
    chunks = [indexed[lo : lo + batch_size] for lo in range(0, len(indexed), batch_size)]
    # each loop's batches as its own DataLoader collates them (collation is not timed here)
    eval_batches = [predict_collate(attacked=False)(c) for c in chunks]
    val_batches = [collate_samples(c, dtype=torch.float32) for c in chunks]
    module.eval()
    with tempfile.TemporaryDirectory() as tmp:
        scorer = EvaluationModule(module.model, tmp)
        ev = [0.0] * (repeats + 1)
        va = [0.0] * (repeats + 1)
        with torch.inference_mode():
            for k in range(repeats + 1):  # pass 0 warms both up (kernels, allocator)
                for i, (e_batch, batch) in enumerate(zip(eval_batches, val_batches, strict=True)):
                    t0 = time.perf_counter()
                    scorer.predict_step(e_batch, i)
                    t1 = time.perf_counter()
                    output = module.model(batch)
                    module.objective(batch, output)
                    module.val_metrics.update(**module._metric_inputs(batch, output))
                    module.val_coverage.update(output.trajectories, batch.extras)
                    t2 = time.perf_counter()
                    ev[k] += t1 - t0
                    va[k] += t2 - t1
                module.val_metrics.reset()
                module.val_coverage.reset()
    n = len(samples)
    return {
        "per_batch_evaluate_samples_per_second": _spread(ev[1:], n),
        "per_batch_validate_samples_per_second": _spread(va[1:], n),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Command line of the benchmark; prints a table (or JSON with ``--json``)."""
    parser = argparse.ArgumentParser(prog="ontrack bench evaluation", description=__doc__)
    parser.add_argument("checkpoint")
    parser.add_argument("--data", required=True)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--limit", type=int)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    r = measure(
        args.checkpoint, args.data, batch_size=args.batch_size, repeats=args.repeats,
        limit=args.limit,
    )  # fmt: skip
    if args.json:
        print(json.dumps(r, sort_keys=True))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"{r['samples']} samples of {r['data']}, batch {r['batch_size']}, "
        f"{r['threads']} threads, {r['repeats']} repeats after a warm-up"
    )
    table.add_column("pass")
    table.add_column("samples/s (median)", justify="right")
    table.add_column("range", justify="right")
    rows = [
        ("evaluate (predict loop)", "evaluate_samples_per_second"),
        ("validate (training loop)", "validate_samples_per_second"),
        ("evaluate, per-batch work (alternating)", "per_batch_evaluate_samples_per_second"),
        ("validate, per-batch work (alternating)", "per_batch_validate_samples_per_second"),
    ]
    for label, key in rows:
        v = r[key]
        table.add_row(label, f"{v['median']:.1f}", f"{v['min']:.1f}-{v['max']:.1f}")
    Console().print(table)
    ratio = r["evaluate_over_validate"]
    per_batch = (
        r["per_batch_evaluate_samples_per_second"]["median"]
        / r["per_batch_validate_samples_per_second"]["median"]
    )
    print(
        f"evaluate / validate: {ratio['median']:.3f} (range {ratio['min']:.3f}-"
        f"{ratio['max']:.3f} over {r['repeats']} paired repeats), {per_batch:.3f} "
        "(per-batch work)"
    )
    print(
        f"ontrack evaluate as a whole (reading the source, the loop, the intervals): "
        f"{r['whole_evaluate_samples_per_second']:.1f} samples/s "
        f"({r['whole_evaluate_seconds']:.1f} s; reading alone took {r['load_seconds']:.1f} s)"
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
