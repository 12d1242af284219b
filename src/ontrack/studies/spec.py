"""Experiment specs: a YAML file per table, trained and reported over several training seeds.

``ontrack study SPEC.yaml --out DIR`` runs one (:func:`run_spec`). A spec names the runs of a
table (each a list of training overrides, as ``ontrack train`` takes them), the overrides they
share (equal budgets), the held-out source every final checkpoint is scored on and the training
seeds; the study is :func:`~ontrack.studies.runner.run_study` of every (run, seed) pair, and
the report is :func:`~ontrack.reporting.build_report`'s Table I (and II) across seeds
(:func:`~ontrack.reporting.build_seed_report`)::

    name: table1_synthetic
    title: Table I on synthetic scenes
    test_source: synthetic:500:100003
    seeds: [0, 1, 2]
    shared: [data.synthetic_scenes=2000, data.synthetic_seed=0, "data.cache_dir=${out}/cache"]
    attack: all                       # optional: Table II (ontrack evaluate --attack all)
    attack_protocol: paper            # optional: faithful (default), paper or s-attack
    curve: {aux: offroad}             # optional: metrics against alpha (curve.png)
    runs:
      - {name: AutoBots, slug: autobots, overrides: [model=autobots_tiny, aux=none]}
      - name: AutoBots + Offroad
        slug: autobots_offroad
        overrides: [model=autobots_tiny, aux=offroad, aux.weights.alpha=0.03]
      - {name: AutoBots (ft), slug: autobots_ft, overrides: [aux=none], finetune_from: autobots}
      - name: AutoBots + Diversity (ft)
        slug: autobots_diversity_ft
        overrides: [aux=diversity]
        finetune_from: autobots
        baseline: autobots_ft         # compared with the fine-tuned control, not the first run
    checks:                           # optional acceptance targets (PASS / FAIL in the report)
      - {row: autobots_offroad, metric: offroad, change_at_most: -50}

Seeds expand every run (a fixed layout, so that finished runs can be copied between study
directories): for training seed ``K`` and run slug ``S`` the training run is ``DIR/runs/S-sK/``
with the overrides ``shared + overrides + [seed=K]``; ``finetune_from: B`` fine-tunes the final
checkpoint of ``B-sK``; the evaluation is ``DIR/evaluations/S-sK/``. ``${out}`` in an override is
the study directory. The file is read into :class:`ExperimentSpec` with OmegaConf (an unknown
key or a value of the wrong type is an error naming the file and the key).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ontrack.studies.layout import next_free
from ontrack.studies.runner import RunSpec, StudyError, StudyResult, log

if TYPE_CHECKING:
    from ontrack.formats.evaluation.reading import Evaluation
    from ontrack.reporting import Report

__all__ = [
    "CheckSpec",
    "CurveSpec",
    "ExperimentSpec",
    "RunEntry",
    "SpecError",
    "expand_runs",
    "load_spec",
    "run_slug",
    "run_spec",
    "spec_yaml",
    "sweep_spec",
]

_MISSING = "???"  # OmegaConf's mandatory value


class SpecError(StudyError):
    """An experiment spec is malformed (the message names the file and the key)."""


@dataclass
class RunEntry:
    """One row of a spec (trained once per seed).

    Attributes:
        name: row name in the report.
        slug: directory stem (``runs/<slug>-s<K>``); the key ``finetune_from``, ``baseline``
            and checks refer to.
        overrides: training overrides of this row (after the spec's ``shared``).
        finetune_from: slug of the row whose final checkpoint (same seed) this row fine-tunes.
        baseline: slug of the row this one is compared with (default: the first row).
    """

    name: str = _MISSING
    slug: str = _MISSING
    overrides: list[str] = field(default_factory=list)
    finetune_from: str | None = None
    baseline: str | None = None


@dataclass
class CurveSpec:
    """The loss-weight figure: metrics against ``aux.weights.alpha`` of every row.

    Attributes:
        aux: the auxiliary loss whose weight is the x axis; every row trains with it or with
            ``aux=none`` (alpha 0).
        metrics: the metrics of the panels.
    """

    aux: str = "offroad"
    metrics: list[str] = field(default_factory=lambda: ["offroad", "min_ade"])


@dataclass
class CheckSpec:
    """An acceptance target (:class:`~ontrack.reporting.Check`)."""

    row: str = _MISSING
    metric: str = _MISSING
    change_at_most: float | None = None
    change_at_least: float | None = None
    compare: str = "estimate"


@dataclass
class ExperimentSpec:
    """An experiment spec (module docstring).

    Attributes:
        name: short name (recorded in ``study.json``).
        title: heading of the report.
        test_source: the held-out source every final checkpoint is evaluated on.
        seeds: training seeds (``seed=K`` of every run).
        shared: training overrides of every run.
        runs: the rows; the first is the baseline.
        attack: scene-attack variants to evaluate too (``"all"``: Table II, the protocol's
            variants).
        attack_protocol: what the attack warps (``ontrack evaluate --attack-protocol``:
            ``faithful``, ``paper`` or ``s-attack``); None: ``faithful``, and not recorded in
            ``study.json`` (studies written before the key keep their record).
        curve: draw the loss-weight figure.
        checks: acceptance targets.
        out: the study directory (set by the command; ``${out}`` in overrides).
    """

    name: str = _MISSING
    test_source: str = _MISSING
    runs: list[RunEntry] = field(default_factory=list)
    title: str = ""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    shared: list[str] = field(default_factory=list)
    attack: str | None = None
    attack_protocol: str | None = None
    curve: CurveSpec | None = None
    checks: list[CheckSpec] = field(default_factory=list)
    out: str = ""


def _omegaconf_error(path: Path, exc: Exception) -> SpecError:
    key = getattr(exc, "full_key", None)
    first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    where = f" (key {key})" if key and str(key) not in first else ""
    return SpecError(f"{path}: {first}{where}")


def _locate(path: Path, raw: Any, exc: Exception) -> SpecError:
    """The error of the first list item that fails alone (OmegaConf's key names no index)."""
    from omegaconf import DictConfig, ListConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(raw, DictConfig):
        for key, kind in (("runs", RunEntry), ("checks", CheckSpec)):
            items = raw.get(key)
            if not isinstance(items, ListConfig):
                continue
            for i, item in enumerate(items):
                try:
                    OmegaConf.merge(OmegaConf.structured(kind), item)
                except (OmegaConfBaseException, ValueError) as inner:
                    named = _omegaconf_error(path, inner)
                    return SpecError(str(named).replace(f"{path}: ", f"{path}: {key}[{i}]: ", 1))
    return _omegaconf_error(path, exc)


def load_spec(
    path: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str] = "",
    seeds: Sequence[int] | None = None,
    attack_protocol: str | None = None,
) -> ExperimentSpec:
    """Read and check an experiment spec.

    Args:
        path: the YAML file.
        out: the study directory (``${out}`` in overrides).
        seeds: replace the spec's seeds.
        attack_protocol: replace the spec's ``attack_protocol`` (checked the same way).

    Raises:
        SpecError: naming the file and the key: an unknown key, a value of the wrong type, a
            missing ``name`` / ``test_source`` / run ``name`` or ``slug``, no runs or seeds,
            duplicate slugs or seeds, a ``finetune_from`` / ``baseline`` / check row naming no
            run, a check without a target or with another ``compare``.
    """
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    file = Path(path)
    try:
        text = file.read_text()
    except OSError as exc:
        raise SpecError(f"{file}: cannot read ({exc.strerror or exc})") from exc
    try:
        raw = OmegaConf.create(text)  # YAML, parsed by OmegaConf's own loader
    except Exception as exc:  # the YAML parser's errors (yaml.YAMLError) are not typed here
        raise SpecError(f"{file}: not a valid YAML mapping ({exc})") from exc
    if not isinstance(raw, DictConfig):
        raise SpecError(f"{file}: expected a mapping of spec keys, got a list")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(ExperimentSpec), raw)
        merged.out = str(out)
        if seeds is not None:
            merged.seeds = list(seeds)
        if attack_protocol is not None:
            merged.attack_protocol = attack_protocol
        spec = OmegaConf.to_object(merged)
    except (OmegaConfBaseException, ValueError) as exc:
        raise _locate(file, raw, exc) from exc
    assert isinstance(spec, ExperimentSpec)
    _check(file, spec)
    return spec


def _check(file: Path, spec: ExperimentSpec) -> None:
    if not spec.runs:
        raise SpecError(f"{file}: runs: expected at least one run")
    if not spec.seeds:
        raise SpecError(f"{file}: seeds: expected at least one training seed")
    if len(set(spec.seeds)) != len(spec.seeds):
        raise SpecError(f"{file}: seeds: repeated values in {spec.seeds}")
    slugs = [r.slug for r in spec.runs]
    for i, r in enumerate(spec.runs):
        if r.slug in slugs[:i]:
            raise SpecError(
                f"{file}: runs[{i}].slug: {r.slug!r} is already the slug of "
                f"runs[{slugs.index(r.slug)}]"
            )
        if not r.slug or "/" in r.slug or r.slug.startswith("."):
            raise SpecError(f"{file}: runs[{i}].slug: expected a directory name, got {r.slug!r}")
        for key in ("finetune_from", "baseline"):
            target = getattr(r, key)
            if target is not None and target not in slugs:
                raise SpecError(
                    f"{file}: runs[{i}].{key}: {target!r} is not a run slug ({', '.join(slugs)})"
                )
        if r.finetune_from == r.slug:
            raise SpecError(f"{file}: runs[{i}].finetune_from: a run cannot fine-tune itself")
        if r.finetune_from is not None:
            parent = spec.runs[slugs.index(r.finetune_from)]
            if parent.finetune_from is not None:
                raise SpecError(
                    f"{file}: runs[{i}].finetune_from: {parent.slug!r} is itself fine-tuned "
                    "(one level of fine-tuning)"
                )
    for i, c in enumerate(spec.checks):
        if c.row not in slugs:
            raise SpecError(f"{file}: checks[{i}].row: {c.row!r} is not a run slug")
        if c.change_at_most is None and c.change_at_least is None:
            raise SpecError(f"{file}: checks[{i}]: expected change_at_most or change_at_least")
        if c.compare not in ("estimate", "low", "high"):
            raise SpecError(
                f"{file}: checks[{i}].compare: expected estimate, low or high, got {c.compare!r}"
            )
    if spec.attack is None and spec.attack_protocol is None:
        return
    from ontrack.attack import AttackProtocol, parse_variants

    if spec.attack_protocol is not None:
        protocols = [p.value for p in AttackProtocol]
        if spec.attack_protocol not in protocols:
            raise SpecError(
                f"{file}: attack_protocol: expected one of {', '.join(protocols)}, "
                f"got {spec.attack_protocol!r}"
            )
        if spec.attack is None:
            raise SpecError(f"{file}: attack_protocol: applies to attacked scenes; give attack")
    try:
        parse_variants(spec.attack, spec.attack_protocol or AttackProtocol.FAITHFUL)
    except ValueError as exc:
        raise SpecError(f"{file}: attack: {exc}") from exc


def run_slug(slug: str, seed: int) -> str:
    """The directory name of run ``slug`` trained with seed ``seed``: ``<slug>-s<seed>``."""
    return f"{slug}-s{seed}"


def expand_runs(spec: ExperimentSpec) -> list[RunSpec]:
    """Every (row, seed) training run of a spec, seed by seed (module docstring's layout)."""
    return [
        RunSpec(
            name=f"{r.name} (seed {k})",
            slug=run_slug(r.slug, k),
            overrides=(*r.overrides, f"seed={k}"),
            finetune_from=None if r.finetune_from is None else run_slug(r.finetune_from, k),
        )
        for k in spec.seeds
        for r in spec.runs
    ]


def _seed_report(spec: ExperimentSpec, evaluations: Mapping[str, Evaluation]) -> Report:
    from ontrack.reporting import Check, SeedGroup, build_seed_report

    groups = [
        SeedGroup(
            name=r.name,
            slug=r.slug,
            evaluations={k: evaluations[run_slug(r.slug, k)] for k in spec.seeds},
            baseline=r.baseline,
        )
        for r in spec.runs
    ]
    checks = [
        Check(c.row, c.metric, c.change_at_most, c.change_at_least, c.compare)  # type: ignore[arg-type]
        for c in spec.checks
    ]
    try:
        return build_seed_report(groups, checks=checks, title=spec.title or spec.name)
    except ValueError as exc:
        raise SpecError(f"spec {spec.name}: {exc}") from exc


def run_spec(
    spec: ExperimentSpec,
    out: str | os.PathLike[str],
    *,
    jobs: int = 1,
    batch_size: int = 64,
    device: str = "cpu",
    limit: int | None = None,
) -> StudyResult:
    """Train every run of ``spec`` for every seed, evaluate, report across seeds (and curve).

    Args:
        spec: the spec (:func:`load_spec`, with the same ``out``).
        out: the study directory: new, one this spec wrote (then it resumes; more seeds add
            runs), or one holding only ``runs/`` with finished runs to adopt.
        jobs: training processes at once.
        batch_size: evaluation batch size.
        device: evaluation device.
        limit: evaluate only the first samples of the test source.

    Returns:
        What :func:`~ontrack.studies.runner.run_study` did (``files`` includes the curve).

    Raises:
        StudyError: as :func:`~ontrack.studies.runner.run_study`; :class:`SpecError` for a
            spec read for another directory, or a curve over rows of another auxiliary loss.
    """
    from ontrack.studies.runner import run_study

    if not spec.out or Path(spec.out).resolve() != Path(out).resolve():
        raise SpecError(
            f"spec {spec.name}: read for the study directory {spec.out or '(none)'!r}, run in "
            f"{str(out)!r}; load it with load_spec(path, out=...) of the same directory "
            "(${out} in its overrides)"
        )
    result = run_study(
        out,
        expand_runs(spec),
        test_source=spec.test_source,
        shared_overrides=spec.shared,
        jobs=jobs,
        batch_size=batch_size,
        device=device,
        limit=limit,
        settings={"kind": "study", "spec": spec.name},
        attack=spec.attack,
        attack_protocol=spec.attack_protocol,
        report_builder=lambda evaluations: _seed_report(spec, evaluations),
    )
    if spec.curve is not None and (result.files or not (result.out / "curve.png").exists()):
        path = next_free(result.out / "curve.png")
        _write_curve(spec, spec.curve, result, path)
        result.files.append(path)
    for path in result.files:
        log(f"wrote {path}")
    return result


def _write_curve(spec: ExperimentSpec, curve: CurveSpec, result: StudyResult, path: Path) -> None:
    from ontrack.formats.evaluation.reading import load_evaluation
    from ontrack.reporting import COLUMNS
    from ontrack.viz.curves import plot_seed_curve

    groups = []
    for r in spec.runs:
        group = [load_evaluation(result.evaluations[run_slug(r.slug, k)]) for k in spec.seeds]
        for e in group:
            config = e.settings.run_config or {}
            kind = (config.get("aux") or {}).get("type", "none")
            if kind not in ("none", curve.aux):
                raise SpecError(
                    f"spec {spec.name}: curve: run {r.slug!r} trains with aux={kind}, not "
                    f"{curve.aux} or none"
                )
        groups.append(group)
    metrics = [(m, COLUMNS.get(m, m)) for m in curve.metrics]
    title = f"{spec.title or spec.name}: {curve.aux} weight, {len(spec.seeds)} seeds"
    plot_seed_curve(groups, path, metrics=metrics, title=title)


def sweep_spec(
    alphas: Sequence[float],
    *,
    test_source: str,
    out: str | os.PathLike[str],
    aux: str = "offroad",
    shared: Sequence[str] = (),
    seeds: Sequence[int] = (0,),
) -> ExperimentSpec:
    """The loss-weight study as a spec: one row per ``alpha`` (0: no auxiliary loss), the curve.

    ``ontrack sweep`` is this spec run by :func:`run_spec` (``--print-spec`` writes it as YAML
    for ``ontrack study``). Rows are ordered by alpha, so the smallest (normally 0) is the
    baseline.

    Raises:
        SpecError: for a negative, non-finite or repeated alpha, or no alpha.
    """
    if not alphas:
        raise SpecError("--alphas: expected at least one weight")
    runs = []
    for alpha in sorted(alphas):
        if not math.isfinite(alpha) or alpha < 0:
            raise SpecError(f"--alphas: expected non-negative weights, got {alpha}")
        if alpha == 0:
            runs.append(RunEntry(name="alpha=0 (no aux)", slug="alpha-0", overrides=["aux=none"]))
        else:
            overrides = [f"aux={aux}", f"aux.weights.alpha={alpha}"]
            runs.append(
                RunEntry(name=f"alpha={alpha:g}", slug=f"alpha-{alpha:g}", overrides=overrides)
            )
    if len({r.slug for r in runs}) != len(runs):
        raise SpecError(f"--alphas: repeated values ({', '.join(f'{a:g}' for a in alphas)})")
    spec = ExperimentSpec(
        name=f"sweep-{aux}",
        title=f"Loss-weight study: {aux} loss, {test_source}",
        test_source=test_source,
        seeds=list(seeds),
        shared=list(shared),
        runs=runs,
        curve=CurveSpec(aux=aux),
        out=str(out),
    )
    _check(Path(out) / "(sweep)", spec)
    return spec


def spec_yaml(spec: ExperimentSpec) -> str:
    """``spec`` as the YAML file :func:`load_spec` reads back (without its study directory)."""
    from omegaconf import OmegaConf

    tree = OmegaConf.to_container(OmegaConf.structured(spec))
    assert isinstance(tree, dict)
    tree.pop("out", None)
    return OmegaConf.to_yaml(tree)
