"""The study runner: train a set of runs, evaluate each on one held-out source, report.

:func:`run_study` is the one way this project trains a set of models for a comparison (the
experiment specs of ``ontrack study`` and the loss-weight sweep of ``ontrack sweep``, both
:mod:`ontrack.studies.spec`): every run is a list of training overrides (the training API of
:mod:`ontrack.training.run`; equal budgets come from giving every run the same shared
overrides), runs are trained by a plain process pool (``jobs`` at once; fine-tuning runs after
the runs they start from), each final checkpoint is scored with
:func:`~ontrack.evaluate.run.evaluate_checkpoint` on the same source, and the report
(:mod:`ontrack.reporting`) is written next to them, in the layout of
:mod:`ontrack.studies.layout`.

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
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ontrack.studies.layout import StudyLayout, latest_numbered, next_free

if TYPE_CHECKING:
    from ontrack.formats.evaluation.reading import Evaluation
    from ontrack.reporting import Report

#: Builds a study's report from its evaluations (slug -> evaluation, in the specs' order).
ReportBuilder = Callable[["Mapping[str, Evaluation]"], "Report"]

__all__ = ["ReportBuilder", "RunSpec", "StudyError", "StudyResult", "log", "run_study"]


class StudyError(ValueError):
    """A study cannot run as asked (bad settings, or a directory that holds something else)."""


@dataclass(frozen=True)
class RunSpec:
    """One training run of a study.

    Attributes:
        name: row name in the report (``"alpha=0.03 (seed 0)"``, ``"AutoBots + Offroad"``).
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


def log(message: str) -> None:
    """One time-stamped progress line of a study (studies run for hours)."""
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def _run_overrides(layout: StudyLayout, spec: RunSpec, shared: Sequence[str]) -> list[str]:
    return [*shared, *spec.overrides, f"run_dir={layout.run_dir(spec.slug)}"]


def train_run(overrides: list[str], finetune_from: str | None, threads: int) -> str:
    """Train one run in this process (the pool's task); returns its final checkpoint."""
    import torch

    from ontrack.training.run import prepare_run, train

    if threads > 0:
        torch.set_num_threads(threads)
    settings, config = prepare_run(overrides, finetune_from=finetune_from)
    train(settings, config, print_summary=False)
    return str(settings.last_checkpoint)


def _merged_record(layout: StudyLayout, settings: dict[str, Any]) -> dict[str, Any]:
    """``settings`` merged into the directory's record; refuses a directory of another study."""
    if not layout.record.is_file():
        slugs = {r["slug"] for r in settings["runs"]}
        if layout.root.exists() and not _only_adoptable_runs(layout, slugs):
            raise StudyError(
                f"{layout.root}: exists, is not empty and holds no {layout.record.name}; choose "
                "a new --out (earlier results are never overwritten)"
            )
        return settings
    saved = json.loads(layout.record.read_text())
    for key, value in settings.items():
        if key != "runs" and saved.get(key) != value:
            raise StudyError(
                f"{layout.root}: holds a study with other settings ({key}: {saved.get(key)!r} "
                f"there, {value!r} now); choose a new --out"
            )
    known = {r["slug"]: r for r in saved.get("runs", [])}
    for run in settings["runs"]:
        if run["slug"] in known and known[run["slug"]] != run:
            raise StudyError(
                f"{layout.root}: run {run['slug']!r} was started with other settings "
                f"({known[run['slug']]} there, {run} now); choose a new --out"
            )
        known[run["slug"]] = run
    return {**settings, "runs": list(known.values())}


def _claim_study_dir(layout: StudyLayout, settings: dict[str, Any]) -> None:
    """Record ``settings`` in the study directory (checked against what it already holds)."""
    from ontrack.io import atomic_write_json

    record = _merged_record(layout, settings)
    layout.root.mkdir(parents=True, exist_ok=True)
    atomic_write_json(layout.record, record)


def _only_adoptable_runs(layout: StudyLayout, slugs: set[str]) -> bool:
    """True if the directory is empty, or holds only ``runs/`` with run directories of ``slugs``."""
    entries = list(layout.root.iterdir())
    if not entries:
        return True
    if [e.name for e in entries] != [layout.runs.name] or not entries[0].is_dir():
        return False
    return all(run.is_dir() and run.name in slugs for run in entries[0].iterdir())


def _validate(layout: StudyLayout, specs: Sequence[RunSpec], shared: Sequence[str]) -> None:
    """Compose every run's configuration before anything trains (fails naming the key)."""
    from ontrack.training.run import prepare_run
    from ontrack.training.settings import ConfigError

    slugs = [s.slug for s in specs]
    if len(set(slugs)) != len(slugs):
        raise StudyError(
            f"runs: duplicate names {sorted({s for s in slugs if slugs.count(s) > 1})}"
        )
    for spec in specs:
        if spec.finetune_from is not None and spec.finetune_from not in slugs:
            raise StudyError(f"{spec.slug}: fine-tunes unknown run {spec.finetune_from!r}")
        if layout.finished(spec.slug):
            continue  # never re-entered (training refuses a finished run_dir); its settings
            # were checked when it trained, and study.json must still match them
        try:
            prepare_run(_run_overrides(layout, spec, shared))
        except ConfigError as exc:
            raise StudyError(f"run {spec.name!r}: configuration error: {exc}") from exc


#: Keys an adopted run may differ in from the study's composition: where things are written,
#: and what fine-tuning fills in from the starting checkpoint.
_PLACE_KEYS = ("run_dir", "resume", "data.cache_dir", "finetune.checkpoint")


def _recipe_changes(layout: StudyLayout, spec: RunSpec, shared: Sequence[str]) -> list[str]:
    """How the saved configuration of a finished run differs from the study's recipe for it."""
    from omegaconf import OmegaConf

    from ontrack.training.compose import compose_config, config_diff
    from ontrack.training.run import config_as_used
    from ontrack.training.settings import ConfigError

    old = OmegaConf.to_container(OmegaConf.load(layout.run_config(spec.slug)), resolve=False)
    overrides = _run_overrides(layout, spec, shared)
    if spec.finetune_from is not None:  # as training gets it: the base run's checkpoint
        overrides = [*overrides, f"finetune.checkpoint={layout.checkpoint(spec.finetune_from)}"]
    new = compose_config(overrides)
    with suppress(ConfigError):  # a recipe that no longer parses is compared as composed
        new = config_as_used(new, finetune=spec.finetune_from is not None)
    ignore = (*_PLACE_KEYS, "model") if spec.finetune_from is not None else _PLACE_KEYS
    previous = {str(k): v for k, v in old.items()} if isinstance(old, dict) else {}
    return [c for c in config_diff(previous, new) if not c.split(":", 1)[0].startswith(ignore)]


def _adoption_notes(
    layout: StudyLayout, specs: Sequence[RunSpec], shared: Sequence[str]
) -> list[str]:
    """How the finished runs this study did not record (copied in) differ from its recipe.

    An adopted run is evaluated as it is; a difference is reported (printed and in the
    report's notes), not hidden: its row then mixes recipes.
    """
    known = set()
    if layout.record.is_file():
        known = {r.get("slug") for r in json.loads(layout.record.read_text()).get("runs", [])}
    notes = []
    for spec in specs:
        adopted = spec.slug not in known and layout.finished(spec.slug)
        if not adopted or not layout.run_config(spec.slug).is_file():
            continue
        if changes := _recipe_changes(layout, spec, shared):
            notes.append(
                f"adopted run {spec.slug} differs from its recipe (saved -> the study's): "
                + "; ".join(changes)
            )
            log(f"warning: {notes[-1]}")
    return notes


def _train_pending(
    layout: StudyLayout, specs: Sequence[RunSpec], shared: Sequence[str], jobs: int
) -> list[str]:
    """Train every unfinished run (independent runs first, then fine-tuning); their slugs."""
    pending = [s for s in specs if not layout.finished(s.slug)]
    threads = max(1, (os.cpu_count() or 1) // jobs)
    trained: list[str] = []
    for phase in (
        [s for s in pending if s.finetune_from is None],
        [s for s in pending if s.finetune_from is not None],
    ):
        if not phase:
            continue
        tasks = [
            (
                _run_overrides(layout, s, shared),
                None if s.finetune_from is None else str(layout.checkpoint(s.finetune_from)),
                threads if jobs > 1 else 0,
            )
            for s in phase
        ]
        log(f"training {', '.join(s.name for s in phase)} ({min(jobs, len(phase))} at once)")
        if jobs == 1 or len(phase) == 1:
            for task in tasks:
                train_run(*task)
        else:
            import multiprocessing

            # spawn: a fresh interpreter per worker (no forked torch / numba thread state).
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
                for done in pool.map(train_run, *zip(*tasks, strict=True)):
                    log(f"  finished {done}")
        trained += [s.slug for s in phase]
    return trained


@dataclass(frozen=True)
class _Evaluation:
    """How every final checkpoint of a study is evaluated (the same for all)."""

    test_source: str
    batch_size: int
    device: str
    limit: int | None
    attack: str | None
    attack_protocol: str | None


def _evaluate_missing(
    layout: StudyLayout, specs: Sequence[RunSpec], how: _Evaluation, result: StudyResult
) -> None:
    """Evaluate every run without a complete evaluation; each renamed into place when done."""
    from ontrack.attack import AttackProtocol, parse_variants
    from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint

    protocol = how.attack_protocol or AttackProtocol.FAITHFUL.value

    layout.evaluations.mkdir(exist_ok=True)
    for s in specs:
        target = layout.evaluation(s.slug)
        result.evaluations[s.slug] = target
        if layout.evaluated(s.slug):
            continue
        if target.exists():
            raise StudyError(f"{target}: exists without a summary.json; move it away to rerun")
        partial = layout.partial_evaluation(s.slug)
        log(f"evaluating {s.name} on {how.test_source}")
        options = EvaluationOptions(
            name=s.name,
            limit=how.limit,
            batch_size=how.batch_size,
            device=how.device,
            attack=parse_variants(how.attack, protocol),
            attack_protocol=protocol,
        )
        evaluate_checkpoint(layout.checkpoint(s.slug), how.test_source, partial, options)
        os.replace(partial, target)
        result.evaluated.append(s.slug)


def _budget_note(layout: StudyLayout, specs: Sequence[RunSpec]) -> str | None:
    """A report note when the runs trained for different numbers of steps (unequal budgets)."""
    steps = {
        s.slug: json.loads(layout.run_metrics(s.slug).read_text())["global_step"] for s in specs
    }
    if len(set(steps.values())) <= 1:
        return None
    by_steps: dict[int, list[str]] = {}
    for slug, n in steps.items():
        by_steps.setdefault(n, []).append(slug)
    return "runs trained for different numbers of steps: " + "; ".join(
        f"{n}: {', '.join(slugs)}" for n, slugs in sorted(by_steps.items())
    )


def _write_report(layout: StudyLayout, result: StudyResult) -> None:
    """Write the report when something was evaluated or it reads differently from the latest.

    An unchanged rerun writes nothing; a changed one writes fresh names (never overwrites).
    """
    from ontrack.io import atomic_write_text
    from ontrack.reporting import render

    assert result.report is not None
    latest = latest_numbered(layout.root / "report.md")
    if result.evaluated or latest is None or latest.read_text() != render(result.report, "md"):
        for fmt in ("md", "csv"):
            path = next_free(layout.root / f"report.{fmt}")
            atomic_write_text(path, render(result.report, fmt))
            result.files.append(path)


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
    attack_protocol: str | None = None,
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
        attack_protocol: the attack's protocol (``faithful``, ``paper``, ``s-attack``); None:
            ``faithful``, not recorded in ``study.json``.
        report_builder: builds the report from the evaluations (slug -> evaluation); None:
            Table I of every evaluation against the first.

    Returns:
        What was trained, evaluated and written.

    Raises:
        StudyError: for a configuration error in any run (before anything trains), or an
            ``out`` that holds another study or other files.
    """
    from ontrack.formats.evaluation.reading import load_evaluation
    from ontrack.reporting import build_report, print_report

    if jobs < 1:
        raise StudyError(f"--jobs: expected at least 1, got {jobs}")
    if not specs:
        raise StudyError("runs: expected at least one run")
    layout = StudyLayout(Path(out))
    shared = list(shared_overrides)
    _validate(layout, specs, shared)
    adoption_notes = _adoption_notes(layout, specs, shared)
    record = {
        **(settings or {}),
        "test_source": test_source,
        "shared_overrides": shared,
        "limit": limit,
        "runs": [asdict(s) | {"overrides": list(s.overrides)} for s in specs],
    }
    if attack is not None:  # recorded only when asked: earlier studies keep their record
        record["attack"] = attack
    if attack_protocol is not None:
        record["attack_protocol"] = attack_protocol
    _claim_study_dir(layout, record)
    result = StudyResult(out=layout.root, trained=_train_pending(layout, specs, shared, jobs))
    how = _Evaluation(test_source, batch_size, device, limit, attack, attack_protocol)
    _evaluate_missing(layout, specs, how, result)
    loaded = {s.slug: load_evaluation(result.evaluations[s.slug]) for s in specs}
    report = (
        build_report(list(loaded.values())) if report_builder is None else report_builder(loaded)
    )
    if note := _budget_note(layout, specs):
        report.notes.append(note)
    report.notes += adoption_notes
    result.report = report
    print_report(report)
    _write_report(layout, result)
    return result
