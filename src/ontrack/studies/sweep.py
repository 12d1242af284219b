"""Studies of several training runs: train each, evaluate each on one held-out source, report.

:func:`run_study` is the one way this project trains a set of models for a comparison (the
loss-weight sweep of ``ontrack sweep``, the experiment specs of ``ontrack study``,
:mod:`ontrack.studies.spec`): every run is a list of training overrides (the training
API of :mod:`ontrack.training.run`; equal budgets come from giving every run the same shared
overrides), runs are trained by a plain process pool (``jobs`` at once; fine-tuning runs after
the runs they start from), each final checkpoint is scored with
:func:`~ontrack.evaluate.run.evaluate_checkpoint` on the same source, and the report
(:mod:`ontrack.reporting`) is written next to them.

A study directory::

    study.json                 what was asked (settings; checked on every rerun)
    runs/<slug>/               one training run each (ontrack train's run directory)
    evaluations/<slug>/        one evaluation directory each (ontrack evaluate's layout)
    report.md, report.csv      Table I of the evaluations (baseline: the first run; a study of
                               a spec: the report across seeds)
    curve.png                  (sweeps) Offroad and minADE against alpha

Rerunning the same study resumes it: a run whose ``metrics.json`` exists (training finished) is
not retrained, a killed run continues from its last checkpoint, an evaluation whose
``summary.json`` exists is kept (evaluations are written to a hidden directory and renamed into
place when complete). Nothing is overwritten: report files of a rerun that evaluated something
new (or whose report reads differently, e.g. after a spec's checks changed) get fresh names
(``report-2.md``, ...). A new study directory that holds nothing but
``runs/`` with finished runs of the study (copied from another study) adopts them: they are
evaluated, not retrained.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ontrack.formats.evaluation.reading import Evaluation
    from ontrack.reporting import Report

#: Builds a study's report from its evaluations (slug -> evaluation, in the specs' order).
ReportBuilder = Callable[["Mapping[str, Evaluation]"], "Report"]

__all__ = [
    "RunSpec",
    "StudyResult",
    "SweepError",
    "run_study",
    "run_sweep",
    "sweep_runs",
]

STUDY_FILE = "study.json"


class SweepError(ValueError):
    """A study cannot run as asked (bad settings, or a directory that holds something else)."""


@dataclass(frozen=True)
class RunSpec:
    """One training run of a study.

    Attributes:
        name: row name in the report (``"alpha=0.03"``, ``"AutoBots + Offroad"``).
        slug: directory name under ``runs/`` and ``evaluations/`` (unique in the study).
        overrides: training overrides of this run (after the study's shared ones).
        finetune_from: slug of the run whose final checkpoint this run fine-tunes, if any.
    """

    name: str
    slug: str
    overrides: tuple[str, ...] = ()
    finetune_from: str | None = None


@dataclass
class StudyResult:
    """What :func:`run_study` did.

    Attributes:
        out: the study directory.
        evaluations: slug -> evaluation directory, in the specs' order.
        trained: slugs trained (or resumed) by this invocation.
        evaluated: slugs evaluated by this invocation.
        files: report and figure files written by this invocation.
        report: the report shown (and written when ``files`` holds it).
    """

    out: Path
    evaluations: dict[str, Path] = field(default_factory=dict)
    trained: list[str] = field(default_factory=list)
    evaluated: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    report: Report | None = None


def _log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def _run_overrides(out: Path, spec: RunSpec, shared: Sequence[str]) -> list[str]:
    return [*shared, *spec.overrides, f"run_dir={out / 'runs' / spec.slug}"]


def _checkpoint(out: Path, slug: str) -> Path:
    return out / "runs" / slug / "checkpoints" / "last.ckpt"


def _finished(out: Path, slug: str) -> bool:
    return (out / "runs" / slug / "metrics.json").is_file() and _checkpoint(out, slug).is_file()


def train_run(overrides: list[str], finetune_from: str | None, threads: int) -> str:
    """Train one run in this process (the pool's task); returns its final checkpoint."""
    import torch

    from ontrack.training.run import prepare_run, train

    if threads > 0:
        torch.set_num_threads(threads)
    settings, config = prepare_run(overrides, finetune_from=finetune_from)
    train(settings, config, print_summary=False)
    return str(settings.last_checkpoint)


def _check_study_dir(out: Path, settings: dict[str, Any]) -> None:
    from ontrack.io import atomic_write_json

    record = out / STUDY_FILE
    if record.is_file():
        saved = json.loads(record.read_text())
        for key, value in settings.items():
            if key in ("runs",):
                continue
            if saved.get(key) != value:
                raise SweepError(
                    f"{out}: holds a study with other settings ({key}: {saved.get(key)!r} there, "
                    f"{value!r} now); choose a new --out"
                )
        known = {r["slug"]: r for r in saved.get("runs", [])}
        for run in settings["runs"]:
            if run["slug"] in known and known[run["slug"]] != run:
                raise SweepError(
                    f"{out}: run {run['slug']!r} was started with other settings "
                    f"({known[run['slug']]} there, {run} now); choose a new --out"
                )
            known[run["slug"]] = run
        settings = {**settings, "runs": list(known.values())}
    elif out.exists() and not _only_adoptable_runs(out, {r["slug"] for r in settings["runs"]}):
        raise SweepError(
            f"{out}: exists, is not empty and holds no {STUDY_FILE}; choose a new --out "
            "(earlier results are never overwritten)"
        )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(record, settings)


def _only_adoptable_runs(out: Path, slugs: set[str]) -> bool:
    """True if ``out`` is empty, or holds only ``runs/`` with run directories of this study."""
    entries = list(out.iterdir())
    if not entries:
        return True
    if [e.name for e in entries] != ["runs"] or not entries[0].is_dir():
        return False
    return all(run.is_dir() and run.name in slugs for run in entries[0].iterdir())


def _validate(out: Path, specs: Sequence[RunSpec], shared: Sequence[str]) -> None:
    """Compose every run's configuration before anything trains (fails naming the key)."""
    from ontrack.training.run import prepare_run
    from ontrack.training.settings import ConfigError

    slugs = [s.slug for s in specs]
    if len(set(slugs)) != len(slugs):
        raise SweepError(
            f"runs: duplicate names {sorted({s for s in slugs if slugs.count(s) > 1})}"
        )
    for spec in specs:
        if spec.finetune_from is not None and spec.finetune_from not in slugs:
            raise SweepError(f"{spec.slug}: fine-tunes unknown run {spec.finetune_from!r}")
        if _finished(out, spec.slug):
            continue  # never re-entered (training refuses a finished run_dir); its settings
            # were checked when it trained, and study.json must still match them
        try:
            prepare_run(_run_overrides(out, spec, shared))
        except ConfigError as exc:
            raise SweepError(f"run {spec.name!r}: configuration error: {exc}") from exc


#: Keys an adopted run may differ in from the study's composition: where things are written,
#: and what fine-tuning fills in from the starting checkpoint.
_PLACE_KEYS = ("run_dir", "resume", "data.cache_dir", "finetune.checkpoint")


def _adoption_notes(out: Path, specs: Sequence[RunSpec], shared: Sequence[str]) -> list[str]:
    """How the finished runs this study did not record (copied in) differ from its recipe.

    An adopted run is evaluated as it is; a difference is reported (printed and in the
    report's notes), not hidden: its row then mixes recipes.
    """
    from omegaconf import OmegaConf

    from ontrack.training.compose import compose_config, config_diff
    from ontrack.training.run import config_as_used
    from ontrack.training.settings import ConfigError

    record = out / STUDY_FILE
    known = set()
    if record.is_file():
        known = {r.get("slug") for r in json.loads(record.read_text()).get("runs", [])}
    notes = []
    for spec in specs:
        saved = out / "runs" / spec.slug / "config.yaml"
        if spec.slug in known or not _finished(out, spec.slug) or not saved.is_file():
            continue
        old = OmegaConf.to_container(OmegaConf.load(saved), resolve=False)
        new = compose_config(_run_overrides(out, spec, shared))
        with suppress(ConfigError):  # a recipe that no longer parses is compared as composed
            new = config_as_used(new, finetune=spec.finetune_from is not None)
        ignore = (*_PLACE_KEYS, "model") if spec.finetune_from is not None else _PLACE_KEYS
        previous = {str(k): v for k, v in old.items()} if isinstance(old, dict) else {}
        changes = [
            c for c in config_diff(previous, new) if not c.split(":", 1)[0].startswith(ignore)
        ]
        if changes:
            notes.append(
                f"adopted run {spec.slug} differs from its recipe (saved -> the study's): "
                + "; ".join(changes)
            )
            _log(f"warning: {notes[-1]}")
    return notes


def _latest(path: Path) -> Path | None:
    """The last of ``path``, ``stem-2.suffix``, ... that :func:`_next_free` handed out."""
    if not path.exists():
        return None
    n = 2
    while (candidate := path.with_name(f"{path.stem}-{n}{path.suffix}")).exists():
        path, n = candidate, n + 1
    return path


def _next_free(path: Path) -> Path:
    if not path.exists():
        return path
    n = 2
    while (candidate := path.with_name(f"{path.stem}-{n}{path.suffix}")).exists():
        n += 1
    return candidate


def run_study(
    out: str | os.PathLike[str],
    specs: Sequence[RunSpec],
    *,
    test_source: str,
    shared_overrides: Sequence[str] = (),
    jobs: int = 1,
    batch_size: int = 64,
    device: str = "cpu",
    limit: int | None = None,
    settings: dict[str, Any] | None = None,
    attack: str | None = None,
    report_builder: ReportBuilder | None = None,
) -> StudyResult:
    """Train, evaluate and report a set of runs (module docstring).

    Args:
        out: the study directory (new, or one this study wrote: then it resumes).
        specs: the runs; the first is the report's baseline.
        test_source: the held-out source every final checkpoint is evaluated on.
        shared_overrides: training overrides of every run (budgets, data, model).
        jobs: training processes at once (a process pool; 1 trains in this process).
        batch_size: evaluation batch size.
        device: evaluation device.
        limit: evaluate only the first samples of ``test_source``.
        settings: more settings to record in ``study.json`` (and check on reruns).
        attack: evaluate every checkpoint with these scene-attack variants too (``"all"``:
            the paper's Table II; see :func:`~ontrack.evaluate.run.evaluate_checkpoint`),
            so that the report shows Table II.
        report_builder: builds the report from the evaluations (slug -> evaluation); None:
            Table I of every evaluation against the first.

    Returns:
        What was trained, evaluated and written.

    Raises:
        SweepError: for a configuration error in any run (before anything trains), or an
            ``out`` that holds another study or other files.
    """
    from ontrack.attack import parse_variants
    from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint
    from ontrack.formats.evaluation.reading import load_evaluation
    from ontrack.io import atomic_write_text
    from ontrack.reporting import build_report, print_report, render

    if jobs < 1:
        raise SweepError(f"--jobs: expected at least 1, got {jobs}")
    if not specs:
        raise SweepError("runs: expected at least one run")
    root = Path(out)
    shared = list(shared_overrides)
    _validate(root, specs, shared)
    adoption_notes = _adoption_notes(root, specs, shared)
    record = {
        **(settings or {}),
        "test_source": test_source,
        "shared_overrides": shared,
        "limit": limit,
        "runs": [asdict(s) | {"overrides": list(s.overrides)} for s in specs],
    }
    if attack is not None:  # recorded only when asked: earlier studies keep their record
        record["attack"] = attack
    _check_study_dir(root, record)
    result = StudyResult(out=root)

    # Training: independent runs first, then the runs that fine-tune them.
    pending = [s for s in specs if not _finished(root, s.slug)]
    threads = max(1, (os.cpu_count() or 1) // jobs)
    for phase in (
        [s for s in pending if s.finetune_from is None],
        [s for s in pending if s.finetune_from is not None],
    ):
        if not phase:
            continue
        tasks = [
            (
                _run_overrides(root, s, shared),
                None if s.finetune_from is None else str(_checkpoint(root, s.finetune_from)),
                threads if jobs > 1 else 0,
            )
            for s in phase
        ]
        _log(f"training {', '.join(s.name for s in phase)} ({min(jobs, len(phase))} at once)")
        if jobs == 1 or len(phase) == 1:
            for task in tasks:
                train_run(*task)
        else:
            import multiprocessing

            # spawn: a fresh interpreter per worker (no forked torch / numba thread state).
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
                for done in pool.map(train_run, *zip(*tasks, strict=True)):
                    _log(f"  finished {done}")
        result.trained += [s.slug for s in phase]

    steps = {
        s.slug: json.loads((root / "runs" / s.slug / "metrics.json").read_text())["global_step"]
        for s in specs
    }
    # Evaluation: every final checkpoint on the same source, into place only when complete.
    (root / "evaluations").mkdir(exist_ok=True)
    for s in specs:
        target = root / "evaluations" / s.slug
        result.evaluations[s.slug] = target
        if (target / "summary.json").is_file():
            continue
        if target.exists():
            raise SweepError(f"{target}: exists without a summary.json; move it away to rerun")
        partial = root / "evaluations" / f".{s.slug}.partial-{os.getpid()}"
        _log(f"evaluating {s.name} on {test_source}")
        options = EvaluationOptions(
            name=s.name, limit=limit, batch_size=batch_size, device=device,
            attack=parse_variants(attack),
        )  # fmt: skip
        evaluate_checkpoint(_checkpoint(root, s.slug), test_source, partial, options)
        os.replace(partial, target)
        result.evaluated.append(s.slug)

    loaded = {s.slug: load_evaluation(result.evaluations[s.slug]) for s in specs}
    report = (
        build_report(list(loaded.values())) if report_builder is None else report_builder(loaded)
    )
    if len(set(steps.values())) > 1:
        by_steps: dict[int, list[str]] = {}
        for slug, n in steps.items():
            by_steps.setdefault(n, []).append(slug)
        report.notes.append(
            "runs trained for different numbers of steps: "
            + "; ".join(f"{n}: {', '.join(slugs)}" for n, slugs in sorted(by_steps.items()))
        )
    report.notes += adoption_notes
    result.report = report
    print_report(report)
    # A new report when something was evaluated, or when it reads differently from the
    # latest one (e.g. a spec's checks or title changed); an unchanged rerun writes nothing.
    latest = _latest(root / "report.md")
    fresh = bool(result.evaluated) or latest is None or latest.read_text() != render(report, "md")
    if fresh:
        for fmt in ("md", "csv"):
            path = _next_free(root / f"report.{fmt}")
            atomic_write_text(path, render(report, fmt))
            result.files.append(path)
    return result


def sweep_runs(alphas: Sequence[float], aux: str = "offroad") -> list[RunSpec]:
    """The runs of a loss-weight sweep: one per ``alpha`` (0 is the baseline without aux).

    Raises:
        SweepError: for a negative, non-finite or repeated alpha.
    """
    specs = []
    for alpha in alphas:
        if not math.isfinite(alpha) or alpha < 0:
            raise SweepError(f"--alphas: expected non-negative weights, got {alpha}")
        if alpha == 0:
            specs.append(RunSpec("alpha=0 (no aux)", "alpha-0", ("aux=none",)))
        else:
            specs.append(
                RunSpec(
                    f"alpha={alpha:g}",
                    f"alpha-{alpha:g}",
                    (f"aux={aux}", f"aux.weights.alpha={alpha}"),
                )
            )
    slugs = [s.slug for s in specs]
    if len(set(slugs)) != len(slugs):
        raise SweepError(f"--alphas: repeated values ({', '.join(f'{a:g}' for a in alphas)})")
    return specs


def run_sweep(
    out: str | os.PathLike[str],
    *,
    alphas: Sequence[float],
    test_source: str,
    overrides: Sequence[str] = (),
    aux: str = "offroad",
    jobs: int = 1,
    batch_size: int = 64,
    device: str = "cpu",
    limit: int | None = None,
) -> StudyResult:
    """The loss-weight study: :func:`run_study` of :func:`sweep_runs`, plus the curve.

    Runs are ordered by alpha (the smallest, normally 0, is the report's baseline); the curve
    (``curve.png``: Offroad and minADE against alpha with their intervals) is written with the
    report.
    """
    from ontrack.formats.evaluation.reading import load_evaluation
    from ontrack.viz.plots import plot_curve

    specs = sweep_runs(sorted(alphas), aux)
    result = run_study(
        out,
        specs,
        test_source=test_source,
        shared_overrides=overrides,
        jobs=jobs,
        batch_size=batch_size,
        device=device,
        limit=limit,
        settings={"kind": "sweep", "aux": aux},
    )
    if result.files or not (result.out / "curve.png").exists():
        path = _next_free(result.out / "curve.png")
        evaluations = [load_evaluation(p) for p in result.evaluations.values()]
        plot_curve(evaluations, path, title=f"Loss-weight study: {aux} loss, {test_source}")
        result.files.append(path)
    for path in result.files:
        _log(f"wrote {path}")
    return result
