"""The paper's experiments at CPU scale, on synthetic scenes with held-out seeds.

``python -m ontrack.training.experiments paper-table --out DIR`` trains, with equal budgets:

- AutoBots baseline, + Offroad and + Direction from scratch (``--steps`` steps each);
- + Diversity and + All fine-tuned from the baseline (``--finetune-steps`` more steps, the
  paper's recipe), next to the baseline fine-tuned for the same steps without auxiliary loss
  (the control those rows should be compared with);
- Wayformer baseline and + Offroad from scratch;
- the offroad loss-weight study (AutoBots + Offroad for each ``--alphas`` value);

evaluates every final model on synthetic scenes from seeds disjoint from training (minADE,
minFDE, MR, Offroad, Direction, Diversity, rates, manoeuvre coverage) and writes
``DIR/table.md``, ``DIR/results.json`` and ``DIR/alpha_curve.png``.

``python -m ontrack.training.experiments throughput --out DIR`` measures training samples/s of
AutoBots (paper and small sizes) with and without the three auxiliary losses.

Sizes default to tiny models, 2000 scenes and 600 steps: about 30 minutes of single-threaded
training in all, run as two processes (``--jobs 2``, the default), so ~15-20 minutes on two free
cores. The paper's own scale needs a GPU and the real datasets (``ontrack train data=cache ...``).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from ontrack.data.samples import SampleConfig

__all__ = ["main", "paper_table", "throughput"]

#: Sample settings of ``data=synthetic`` (the training runs) and of the test scenes.
SAMPLE_CONFIG = SampleConfig(
    num_agents=8, polyline_spacing=2.0, polyline_points=10, max_polylines=64
)

#: Offroad weights of the loss-weight study besides ``offroad_alpha`` (0.03, selected from it:
#: the largest reduction of the Offroad metric, -75%, with minADE within the baseline's noise).
ALPHAS = (0.003, 0.01, 0.1)

_TERMS = ("offroad", "direction", "diversity")

#: Groups of rows of :func:`paper_table`.
PARTS = ("autobots", "finetune", "wayformer", "sweep")

COLUMNS = (
    ("min_ade", "minADE"),
    ("min_fde", "minFDE"),
    ("miss_rate", "MR"),
    ("offroad", "Offroad"),
    ("direction", "Direction"),
    ("diversity", "Diversity"),
    ("offroad_mode_rate", "Off-mode rate"),
    ("wrong_direction_rate", "Wrong-dir rate"),
    ("maneuver_coverage", "Coverage"),
    ("maneuver_coverage_multi", "Coverage (multi)"),
)


def _slug(name: str) -> str:
    """A directory name for a row name (``AutoBots + Offroad`` -> ``autobots_offroad``)."""
    cleaned = "".join(c.lower() if c.isalnum() or c == "." else "_" for c in name)
    return "_".join(p for p in cleaned.split("_") if p)


def _log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def _test_metrics(module: Any, test_source: str, cache: Path, batch_size: int) -> dict[str, float]:
    from ontrack.training.data import TrainingDataModule
    from ontrack.training.run import evaluate

    dm = TrainingDataModule(
        test_source,
        cache,
        SAMPLE_CONFIG,
        batch_size=batch_size,
        val_fraction=1.0,
    )
    dm.prepare_data()
    dm.setup()
    return evaluate(module, dm)


def paper_table(
    out: Path,
    *,
    scenes: int = 2000,
    test_scenes: int = 500,
    steps: int = 600,
    finetune_steps: int = 200,
    alphas: Sequence[float] = ALPHAS,
    offroad_alpha: float = 0.03,
    direction_alpha: float = 0.05,
    diversity_alpha: float = 0.05,
    include_wayformer: bool = True,
    seed: int = 0,
    parts: Sequence[str] = PARTS,
    results_name: str = "results.json",
) -> dict[str, Any]:
    """Run the table (module docstring); returns and writes the results.

    Args:
        out: output directory.
        scenes: synthetic training scenes (seeds from ``seed``; 10% held out for validation).
        test_scenes: held-out test scenes (seeds from ``seed + 100003``, disjoint).
        steps: optimiser steps of every from-scratch run.
        finetune_steps: steps of every fine-tuning run.
        alphas: extra offroad weights of the loss-weight study.
        offroad_alpha: ``alpha`` of the + Offroad rows (``w_orig = w_off = 1``).
        direction_alpha: ``alpha`` of + Direction.
        diversity_alpha: ``alpha`` of + Diversity.
        include_wayformer: also train the Wayformer rows.
        seed: base seed of the training scenes and of the runs.
        parts: which groups of rows to run (:data:`PARTS`); ``finetune`` without ``autobots``
            fine-tunes the baseline checkpoint already in ``out``. Several processes may run
            different parts into the same ``out`` (each with its own ``results_name``);
            :func:`report` merges them.
        results_name: file of this invocation's rows.
    """
    from ontrack.training.run import prepare_run, train

    out.mkdir(parents=True, exist_ok=True)
    cache = out / "cache"
    test_source = f"synthetic:{test_scenes}:{seed + 100003}"
    common = [
        f"data.synthetic_scenes={scenes}",
        f"data.synthetic_seed={seed}",
        f"data.cache_dir={cache}",
        "data.val_fraction=0.1",
        "trainer.enable_progress_bar=false",
        "trainer.log_every_n_steps=50",
        "trainer.limit_val_batches=4",
        "trainer.checkpoint_every_n_steps=200",
        f"seed={seed}",
        "resume=false",
    ]
    scratch = [*common, f"trainer.max_steps={steps}"]
    rows: dict[str, dict[str, Any]] = {}
    started = time.perf_counter()

    def run(name: str, overrides: Sequence[str], finetune_from: Path | None = None) -> Path:
        _log(f"training {name}")
        settings, cfg = prepare_run(
            [*overrides, f"run_dir={out / 'runs' / _slug(name)}"], finetune_from=finetune_from
        )
        result = train(settings, cfg, print_summary=False)
        metrics = _test_metrics(result.module, test_source, cache, settings.data.batch_size)
        rows[name] = {
            "metrics": metrics,
            "seconds": result.seconds,
            "steps": result.global_step,
            "overrides": list(overrides),
            "finetuned_from": None if finetune_from is None else str(finetune_from),
            "aux": {k: float(v) for k, v in vars(settings.aux.weights).items()},
        }
        _log(
            f"  {name}: minADE {metrics['min_ade']:.3f} offroad {metrics['offroad']:.3f} "
            f"({result.seconds:.0f} s)"
        )
        (out / results_name).write_text(json.dumps({"rows": rows}, indent=2) + "\n")
        return settings.last_checkpoint

    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"parts: unknown {sorted(unknown)}; known: {', '.join(PARTS)}")
    ab = [*scratch, "model=autobots_tiny"]
    base_ckpt = out / "runs" / _slug("AutoBots") / "checkpoints" / "last.ckpt"
    if "autobots" in parts:
        base_ckpt = run("AutoBots", [*ab, "aux=none"])
        run("AutoBots + Offroad", [*ab, "aux=offroad", f"aux.weights.alpha={offroad_alpha}"])
        run("AutoBots + Direction", [*ab, "aux=direction", f"aux.weights.alpha={direction_alpha}"])
    if "finetune" in parts:
        ft = [*common, f"finetune.max_steps={finetune_steps}"]
        run("AutoBots (fine-tuned, no aux)", [*ft, "aux=none"], base_ckpt)
        run(
            "AutoBots + Diversity (ft)",
            [*ft, "aux=diversity", f"aux.weights.alpha={diversity_alpha}"],
            base_ckpt,
        )
        run(
            "AutoBots + All (ft)",
            [
                *ft,
                "aux=all",
                f"aux.weights.alpha={offroad_alpha}",
                "aux.weights.offroad=1.0",
                f"aux.weights.direction={direction_alpha / offroad_alpha}",
                f"aux.weights.diversity={diversity_alpha / offroad_alpha}",
            ],
            base_ckpt,
        )
    if include_wayformer and "wayformer" in parts:
        wf = [*scratch, "model=wayformer_tiny", "optim.lr=1e-3"]
        run("Wayformer", [*wf, "aux=none"])
        run("Wayformer + Offroad", [*wf, "aux=offroad", f"aux.weights.alpha={offroad_alpha}"])
    if "sweep" in parts:
        for alpha in alphas:
            if alpha != offroad_alpha:
                run(
                    f"AutoBots + Offroad a={alpha:g}",
                    [*ab, "aux=offroad", f"aux.weights.alpha={alpha}"],
                )
    results = {
        "rows": rows,
        "settings": {
            "scenes": scenes,
            "test_source": test_source,
            "steps": steps,
            "finetune_steps": finetune_steps,
            "offroad_alpha": offroad_alpha,
            "direction_alpha": direction_alpha,
            "diversity_alpha": diversity_alpha,
            "alphas": list(alphas),
            "seconds": time.perf_counter() - started,
            "threads": torch.get_num_threads(),
        },
    }
    (out / results_name).write_text(json.dumps(results, indent=2) + "\n")
    merged = report(out)
    print(_markdown(merged))
    return results


def report(out: Path) -> dict[str, Any]:
    """Merge every ``*.json`` row file in ``out`` into ``table.md`` and ``alpha_curve.png``.

    Rows keep the order of the table (``results.json`` first); settings are the first complete
    file's, and the total time is the sum of the rows' training times. Files of interrupted
    invocations (rows but no settings yet) count too.
    """
    files = sorted(out.glob("*.json"), key=lambda p: (p.name != "results.json", p.name))
    rows: dict[str, Any] = {}
    settings: dict[str, Any] = {}
    for path in files:
        data = json.loads(path.read_text())
        if not isinstance(data, dict):
            continue
        if (
            "rows" not in data
            and data
            and all(isinstance(v, dict) and "metrics" in v for v in data.values())
        ):
            data = {"rows": data}  # a bare row mapping
        if "rows" not in data:
            continue
        rows.update(data["rows"])
        if not settings and "settings" in data:
            settings = dict(data["settings"])
    if not rows:
        raise FileNotFoundError(f"no result files in {out}")
    settings.setdefault("scenes", "?")
    settings.setdefault("steps", "?")
    settings.setdefault("finetune_steps", "?")
    settings.setdefault("test_source", "?")
    settings["seconds"] = sum(float(r.get("seconds", 0.0)) for r in rows.values())
    merged = {"rows": _ordered(rows), "settings": settings}
    (out / "table.md").write_text(_markdown(merged))
    _alpha_curve(merged, out / "alpha_curve.png")
    return merged


def _ordered(rows: dict[str, Any]) -> dict[str, Any]:
    def key(name: str) -> tuple[int, float]:
        if name.startswith("AutoBots + Offroad a="):
            return (1, float(name.split("=", 1)[1]))
        return (0, 0.0)

    return {name: rows[name] for name in sorted(rows, key=key)}


def _alpha_points(results: dict[str, Any]) -> list[tuple[float, dict[str, float]]]:
    rows = results["rows"]
    points = [(0.0, rows["AutoBots"]["metrics"])]
    for name, row in rows.items():
        if name == "AutoBots + Offroad" or name.startswith("AutoBots + Offroad a="):
            points.append((row["aux"]["alpha"], row["metrics"]))
    return sorted(points, key=lambda p: p[0])


def _markdown(results: dict[str, Any]) -> str:
    s = results["settings"]
    lines = [
        "# Auxiliary losses on synthetic scenes (held-out seeds)",
        "",
        f"Training: {s['scenes']} synthetic scenes, {s['steps']} steps from scratch; fine-tuning "
        f"{s['finetune_steps']} steps from the baseline. Test: `{s['test_source']}`. "
        f"Training time of the rows: {s['seconds'] / 60:.1f} min (single-threaded).",
        "",
        "| model | alpha | " + " | ".join(label for _, label in COLUMNS) + " | time (s) |",
        "|---|---:|" + "---:|" * (len(COLUMNS) + 1),
    ]
    base = results["rows"].get("AutoBots", {}).get("metrics", {})
    for name, row in results["rows"].items():
        m = row["metrics"]
        cells = [f"{m.get(key, float('nan')):.3f}" for key, _ in COLUMNS]
        w = row.get("aux", {})
        shown = f"{w['alpha']:g}" if any(w.get(k, 0) for k in _TERMS) else "-"
        lines.append(f"| {name} | {shown} | " + " | ".join(cells) + f" | {row['seconds']:.0f} |")
    if base:
        lines += ["", "Relative to the AutoBots baseline:", ""]
        for a, m in _alpha_points(results)[1:]:
            d_off = 100 * (m["offroad"] / max(base["offroad"], 1e-12) - 1)
            d_ade = 100 * (m["min_ade"] / base["min_ade"] - 1)
            lines.append(f"- offroad alpha={a:g}: Offroad {d_off:+.0f}%, minADE {d_ade:+.1f}%")
    return "\n".join(lines) + "\n"


def _alpha_curve(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = _alpha_points(results)
    if len(points) < 2:
        return
    xs = [p[0] for p in points]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key, label in ((axes[0], "min_ade", "minADE (m)"), (axes[1], "offroad", "Offroad")):
        ax.plot(xs, [p[1][key] for p in points], "o-")
        ax.plot([0.0], [points[0][1][key]], "o", color="red", label="baseline")
        ax.set_xscale("symlog", linthresh=min(x for x in xs if x > 0))
        ax.set_xlabel("alpha (offroad weight)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("AutoBots (tiny) + Offroad loss: weight study on synthetic scenes")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------- throughput


def _train_step(model: Any, opt: torch.optim.Optimizer, aux: Any, batch: Any) -> None:
    """Forward, model loss (+ auxiliary losses when ``aux`` is given), backward, clip, step."""
    out = model(batch)
    loss, _ = model.loss(out, batch)
    if aux is not None:
        loss = aux(
            out.trajectories,
            area=batch.area,
            centerlines=batch.centerlines,
            start=batch.start,
            original_loss=loss,
        ).total
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
    opt.step()


def _aux_only_seconds(model: Any, aux: Any, batch: Any, repeats: int) -> float:
    """Fastest forward + backward of the auxiliary losses alone on the model's predictions."""
    with torch.no_grad():
        pred = model(batch).trajectories
    best = math.inf
    for _ in range(repeats + 1):
        leaf = pred.clone().requires_grad_(True)
        t0 = time.perf_counter()
        out = aux(leaf, area=batch.area, centerlines=batch.centerlines, start=batch.start)
        out.total.backward()
        best = min(best, time.perf_counter() - t0)
    return best


def throughput(
    out: Path | None = None,
    *,
    batch_size: int = 32,
    repeats: int = 6,
    threads: Sequence[int] = (1, 2),
) -> dict[str, Any]:
    """Training samples/s of AutoBots (paper and small) with and without the auxiliary losses.

    One optimiser step = forward, model loss (+ the three auxiliary losses), backward, Adam step,
    on a synthetic batch with the papers' input sizes (16 agents, 256 polylines of 20 points,
    6 modes x 60 steps). Steps with and without the auxiliary losses are interleaved and the
    fastest of ``repeats`` is kept (the machine may be shared: the minimum is the robust
    estimate); the auxiliary losses are also timed alone (forward + backward on the model's
    predictions), which is their cost inside a step.
    """
    from ontrack.data.datamodule import SampleDataModule
    from ontrack.losses.auxiliary import AuxiliaryLoss, LossWeights
    from ontrack.models.registry import build_model

    dm = SampleDataModule(synthetic_scenes=batch_size * 2, batch_size=batch_size, val_fraction=0.0)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    sizes: dict[str, dict[str, Any]] = {
        "paper": {"preset": "paper"},
        "small": {
            "preset": "tiny",
            "d_model": 64,
            "num_heads": 4,
            "d_ff": 128,
            "map_hidden": 32,
            "encoder_layers": 1,
            "decoder_layers": 1,
        },
    }
    aux = AuxiliaryLoss(LossWeights(1.0, 1.0, 1.0, 1.0, 1.0), max_diversity_distance=20.0)
    rows: list[dict[str, Any]] = []
    before = torch.get_num_threads()
    try:
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            for size, kwargs in sizes.items():
                torch.manual_seed(0)
                model = build_model("autobots", **kwargs)
                opt = torch.optim.Adam(model.parameters(), lr=1e-4)
                for _ in range(2):  # warm-up
                    _train_step(model, opt, aux, batch)
                times: dict[bool, list[float]] = {False: [], True: []}
                for _ in range(repeats):  # interleaved, so load changes hit both alike
                    for use_aux in (False, True):
                        t0 = time.perf_counter()
                        _train_step(model, opt, aux if use_aux else None, batch)
                        times[use_aux].append(time.perf_counter() - t0)
                aux_only = _aux_only_seconds(model, aux, batch, repeats)
                row: dict[str, Any] = {
                    "threads": n_threads,
                    "size": size,
                    "parameters": model.num_parameters(),
                    "step_s": min(times[False]),
                    "step_aux_s": min(times[True]),
                    "step_s_median": statistics.median(times[False]),
                    "step_aux_s_median": statistics.median(times[True]),
                    "aux_only_s": aux_only,
                }
                rows.append(row)
                _log(
                    f"threads={n_threads} {size}: {row['step_s'] * 1e3:.0f} ms/step, "
                    f"{row['step_aux_s'] * 1e3:.0f} with aux (aux alone {aux_only * 1e3:.0f} ms)"
                )
    finally:
        torch.set_num_threads(before)
    lines = [
        f"AutoBots training throughput, batch {batch_size}, CPU (fastest of {repeats} "
        "interleaved steps; the aux losses alone: forward + backward on the predictions)",
        "",
        "| threads | size | params | samples/s | samples/s + 3 aux | step overhead "
        "| aux alone (ms) | aux alone / step |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        overhead = 100 * (r["step_aux_s"] / r["step_s"] - 1)
        share = 100 * r["aux_only_s"] / r["step_s"]
        lines.append(
            f"| {r['threads']} | {r['size']} | {r['parameters']} | "
            f"{batch_size / r['step_s']:.1f} | {batch_size / r['step_aux_s']:.1f} | "
            f"{overhead:+.0f}% | {r['aux_only_s'] * 1e3:.0f} | {share:.0f}% |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    result = {"rows": rows, "table": text}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "throughput.json").write_text(json.dumps(result, indent=2) + "\n")
        (out / "throughput.md").write_text(text)
    return result


def _two_jobs(args: argparse.Namespace, argv: list[str]) -> int:
    """Run the table as two processes sharing the prepared caches, then merge their rows."""
    import subprocess

    from ontrack.data.cache import prepare_cache

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    _log("preparing the sample caches")
    for source in (f"synthetic:{args.scenes}:0", f"synthetic:{args.test_scenes}:100003"):
        prepare_cache(source, out / "cache", SAMPLE_CONFIG, workers=2)
    base = [a for a in argv if not a.startswith("--jobs=")]
    for option in ("--jobs", "--parts", "--results-name"):
        base = _strip_option(base, option)
    groups = (("autobots", "finetune"), ("wayformer", "sweep"))
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "ontrack.training.experiments",
                *base,
                "--jobs",
                "1",
                "--parts",
                *group,
                "--results-name",
                f"results-{i}.json" if i else "results.json",
            ],
            stdout=open(out / f"job-{i}.log", "w"),  # noqa: SIM115 - closed with the process
            stderr=subprocess.STDOUT,
        )
        for i, group in enumerate(groups)
    ]
    codes = [p.wait() for p in procs]
    if any(codes):
        _log(f"a job failed ({codes}); see {out}/job-*.log")
        return 1
    print(_markdown(report(out)))
    return 0


def _strip_option(argv: list[str], option: str) -> list[str]:
    """``argv`` without ``option`` and its values (up to the next ``--flag``)."""
    out: list[str] = []
    skipping = False
    for a in argv:
        if a == option:
            skipping = True
            continue
        if skipping and not a.startswith("--"):
            continue
        skipping = False
        out.append(a)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line of ``python -m ontrack.training.experiments``."""
    parser = argparse.ArgumentParser(prog="python -m ontrack.training.experiments")
    sub = parser.add_subparsers(dest="command", required=True)
    table = sub.add_parser("paper-table", help="the paper's table on synthetic scenes")
    table.add_argument("--out", type=Path, required=True)
    table.add_argument("--scenes", type=int, default=2000)
    table.add_argument("--test-scenes", type=int, default=500)
    table.add_argument("--steps", type=int, default=600)
    table.add_argument("--finetune-steps", type=int, default=200)
    table.add_argument("--alphas", type=float, nargs="*", default=list(ALPHAS))
    table.add_argument("--offroad-alpha", type=float, default=0.03)
    table.add_argument("--direction-alpha", type=float, default=0.05)
    table.add_argument("--diversity-alpha", type=float, default=0.05)
    table.add_argument("--no-wayformer", action="store_true")
    table.add_argument("--threads", type=int, default=1, help="torch threads")
    table.add_argument("--parts", nargs="*", default=list(PARTS), choices=PARTS)
    table.add_argument("--results-name", default="results.json")
    table.add_argument(
        "--jobs",
        type=int,
        default=2,
        choices=(1, 2),
        help="2: two single-threaded processes (AutoBots + fine-tuning | Wayformer + sweep)",
    )
    rep = sub.add_parser("report", help="merge the result files of DIR into table.md and the plot")
    rep.add_argument("--out", type=Path, required=True)
    tp = sub.add_parser("throughput", help="training samples/s with and without the aux losses")
    tp.add_argument("--out", type=Path, default=None)
    tp.add_argument("--batch-size", type=int, default=32)
    tp.add_argument("--repeats", type=int, default=6)
    tp.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    args = parser.parse_args(argv)
    if args.command == "paper-table" and args.jobs == 2:
        return _two_jobs(args, list(argv if argv is not None else sys.argv[1:]))
    if args.command == "paper-table":
        torch.set_num_threads(args.threads)
        paper_table(
            args.out,
            scenes=args.scenes,
            test_scenes=args.test_scenes,
            steps=args.steps,
            finetune_steps=args.finetune_steps,
            alphas=args.alphas,
            offroad_alpha=args.offroad_alpha,
            direction_alpha=args.direction_alpha,
            diversity_alpha=args.diversity_alpha,
            include_wayformer=not args.no_wayformer,
            parts=args.parts,
            results_name=args.results_name,
        )
    elif args.command == "report":
        print(_markdown(report(args.out)))
    else:
        throughput(args.out, batch_size=args.batch_size, repeats=args.repeats, threads=args.threads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
