"""Run directories: which state one is in, and where a new run goes. Nothing here deletes.

A run directory is one of:

- ``new``: absent or empty;
- ``unfinished``: it holds a run's ``config.yaml`` but no ``metrics.json`` (killed, or still
  running); ``resume`` continues it from ``checkpoints/last.ckpt``;
- ``finished``: it holds ``metrics.json``, the file a run writes last; never re-entered;
- ``occupied``: it holds something else; never written into.

Without ``run_dir`` the directory is ``runs/<model>-<aux>-<hash>`` (hash of the resolved
configuration); when that one holds a finished run, the next free ``...-2``, ``...-3`` is used,
so the same command run twice gives two runs side by side.

A run *claims* its directory before it writes anything (:func:`claimed_run_dir`, the project's
output-claim rule: :class:`ontrack.io.OutputLock` on :data:`ontrack.io.LOCK_FILE` inside it,
held while the run trains, released by the operating system if the process dies). Of two runs
started together on one directory, one trains; the other takes the next free automatic name,
or, with an explicit ``run_dir``, stops with an error naming the process that holds it. A run
that enters an unfinished directory must be the same run: its model and data settings must be
those of the saved ``config.yaml`` (:func:`check_same_run`), checked before anything is written.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

from ontrack.io import LOCK_FILE, OutputBusyError, OutputLock, remove_stale_temporaries
from ontrack.training.settings import ConfigError, ResumeMode, RunSettings

__all__ = [
    "CONFIG_FILE",
    "FINISHED_FILE",
    "LAST_CHECKPOINT",
    "RunDirChoice",
    "RunDirError",
    "RunState",
    "check_same_run",
    "choose_run_dir",
    "claimed_run_dir",
    "finished_summary",
    "is_ddp_child",
    "resumes",
    "run_name",
    "run_state",
]

#: Written last by a finished run (final metrics); its presence marks the run as finished.
FINISHED_FILE = "metrics.json"
#: The configuration a run trained with (written when it starts).
CONFIG_FILE = "config.yaml"
#: The resumable checkpoint, relative to the run directory (the final weights once finished).
LAST_CHECKPOINT = Path("checkpoints") / "last.ckpt"

RunState = Literal["new", "unfinished", "finished", "occupied"]


class RunDirError(ConfigError):
    """A run directory cannot take the requested run; the message names it and says why."""


def run_state(run_dir: Path) -> RunState:
    """The state of ``run_dir`` (see the module docstring)."""
    if not run_dir.exists():
        return "new"
    if not run_dir.is_dir():
        return "occupied"
    if (run_dir / FINISHED_FILE).is_file():
        return "finished"
    if (run_dir / CONFIG_FILE).is_file():
        return "unfinished"
    # The lock file of a claim (a run that has not written yet, or was killed before) is no run.
    return "new" if all(p.name == LOCK_FILE for p in run_dir.iterdir()) else "occupied"


def finished_summary(run_dir: Path, metrics: Mapping[str, Any] | None = None) -> str:
    """One line about a finished run: its path, step, checkpoint and first metrics."""
    try:
        payload = json.loads((run_dir / FINISHED_FILE).read_text())
    except (OSError, ValueError) as exc:
        return f"{run_dir} (unreadable {FINISHED_FILE}: {exc})"
    values = metrics if metrics is not None else payload.get("metrics") or {}
    shown = ", ".join(
        f"{k} {v:.4f}" for k, v in list(values.items())[:3] if isinstance(v, int | float)
    )
    step = payload.get("global_step", "?")
    return f"{run_dir} (step {step}; {shown or 'no metrics'}; see {run_dir / FINISHED_FILE})"


@dataclass(frozen=True)
class RunDirChoice:
    """Where a run goes.

    Attributes:
        run_dir: the directory.
        resume: True when it continues the unfinished run there.
        finished: finished runs of the same configuration that were passed over (auto names).
    """

    run_dir: Path
    resume: bool
    finished: tuple[Path, ...] = ()


def choose_run_dir(requested: Path, *, explicit: bool, resume: ResumeMode) -> RunDirChoice:
    """Pick the run directory for a run, never one that holds results it would overwrite.

    Args:
        requested: the user's ``run_dir``, or the automatic ``runs/<name>`` when not
            ``explicit``.
        explicit: the user named the directory.
        resume: ``auto``: continue an unfinished run, else start a new one; ``true``: continue
            an unfinished run (an error otherwise); ``false``: always a new run.

    Raises:
        RunDirError: ``explicit`` and the directory is finished (its summary in the message),
            occupied, or unfinished with ``resume=false``; ``resume=true`` without an
            unfinished run with a checkpoint to continue.
    """
    if explicit:
        state = run_state(requested)
        if resume == "true" and state == "finished":
            _check_resumable(requested, resume, state)
        if state == "finished":
            raise RunDirError(
                "run_dir",
                f"{finished_summary(requested)} is a finished run and is never re-entered; "
                "choose a new run_dir=... (or leave run_dir unset: each run gets its own)",
            )
        if state == "occupied":
            raise RunDirError(
                "run_dir", f"{requested} holds files that are not a run; choose another run_dir"
            )
        if state == "unfinished" and resume == "false":
            raise RunDirError(
                "run_dir",
                f"{requested} holds an unfinished run; resume=false never overwrites it: "
                "resume it (resume=auto) or choose another run_dir",
            )
        _check_resumable(requested, resume, state)
        return RunDirChoice(requested, resume != "false" and _has_checkpoint(requested))
    finished: list[Path] = []
    for k in range(1, 10_000):
        candidate = requested if k == 1 else requested.with_name(f"{requested.name}-{k}")
        state = run_state(candidate)
        if state == "finished":
            finished.append(candidate)
        elif state == "new" and resume != "true":
            return RunDirChoice(candidate, False, tuple(finished))
        elif state == "unfinished" and resume != "false":
            _check_resumable(candidate, resume, state)
            return RunDirChoice(candidate, _has_checkpoint(candidate), tuple(finished))
        elif state == "new":
            break
    if resume == "true":
        _check_resumable(requested, resume, "finished" if finished else "new", finished)
    raise RunDirError("run_dir", f"no free directory next to {requested}")  # pragma: no cover


def _has_checkpoint(run_dir: Path) -> bool:
    return (run_dir / LAST_CHECKPOINT).is_file()


def _check_resumable(
    run_dir: Path, resume: ResumeMode, state: RunState, finished: list[Path] | None = None
) -> None:
    if resume != "true":
        return
    if state == "finished" or finished:
        last = finished[-1] if finished else run_dir
        raise RunDirError(
            "resume",
            f"{finished_summary(last)} is finished: resume=true continues only an unfinished "
            "run (leave resume unset to start a new run)",
        )
    if not _has_checkpoint(run_dir):
        raise RunDirError("resume", f"resume=true but {run_dir / LAST_CHECKPOINT} does not exist")


def run_name(cfg: Mapping[str, Any]) -> str:
    """``<model>-<size>-<aux>[-ft]-<hash>``: the automatic run directory name of a configuration.

    The hash is of the resolved configuration without ``resume`` and ``run_dir``, so the same
    run asked for twice gets the same name (and :func:`choose_run_dir` the next free ``-k``).
    """
    body = {k: v for k, v in cfg.items() if k not in ("resume", "run_dir")}
    digest = hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()
    model = cfg.get("model", {}) or {}
    aux = cfg.get("aux", {}) or {}
    width = (model.get("kwargs") or {}).get("d_model")
    size = f"d{width}" if width else str(model.get("preset", ""))
    stem = f"{model.get('name', 'model')}-{size}-{aux.get('type', 'none')}"
    if (cfg.get("finetune") or {}).get("checkpoint"):
        stem += "-ft"
    return f"{stem}-{digest[:8]}"


def is_ddp_child() -> bool:
    """Whether this process is a DDP worker that Lightning's launcher started (rank > 0)."""
    return os.environ.get("LOCAL_RANK", "0") != "0" or os.environ.get("NODE_RANK", "0") != "0"


def resumes(run_dir: Path, last: Path, resume: ResumeMode) -> bool:
    """Whether the run about to start in ``run_dir`` continues from its checkpoint ``last``.

    The last check before a run writes (its directory was chosen by :func:`choose_run_dir`):
    ``resume=true`` always continues, ``auto`` when ``last`` exists, ``false`` never.

    Raises:
        RunDirError: ``run_dir`` holds a finished run, or it is not empty and ``resume=false``
            (except in a DDP worker: the directory is the one rank 0 just started).
    """
    state = run_state(run_dir)
    if state == "finished":
        raise RunDirError(
            "run_dir", f"{finished_summary(run_dir)} is a finished run and is never re-entered"
        )
    resume_run = resume == "true" or (resume == "auto" and last.is_file())
    if not resume_run and state != "new" and resume == "false" and not is_ddp_child():
        raise RunDirError("run_dir", f"{run_dir} is not empty; resume=false never overwrites it")
    return resume_run


def check_same_run(run_dir: Path, settings: RunSettings) -> None:
    """Refuse to enter ``run_dir`` with another model or other data than its saved run's.

    Reads ``run_dir/config.yaml`` (nothing to check when absent) and compares its model and
    data settings (:func:`~ontrack.training.schema.model_and_data_settings`, defaults filled
    in) with ``settings``. Trainer, optimiser and evaluation settings may change on resume.

    Raises:
        RunDirError: naming the run directory and each differing field with both values, or
            a saved configuration that cannot be read.
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from ontrack.training.schema import model_and_data_settings

    saved = run_dir / CONFIG_FILE
    if not saved.is_file():
        return
    try:
        tree = OmegaConf.to_container(OmegaConf.load(saved), resolve=True)
        if not isinstance(tree, dict):
            raise ConfigError("config", "expected a mapping")
        model, data = model_and_data_settings({str(k): v for k, v in tree.items()})
    except (OSError, OmegaConfBaseException, ConfigError) as exc:
        raise RunDirError(
            "run_dir", f"{saved} cannot be read back ({exc}); choose another run_dir"
        ) from None
    saved_model, given_model = asdict(model), asdict(settings.model)
    if model.name != settings.model.name:  # the kwargs of two models do not compare
        saved_model, given_model = {"name": model.name}, {"name": settings.model.name}
    differences = [
        *_differences("model", saved_model, given_model),
        *_differences("data", asdict(data), asdict(settings.data)),
    ]
    if differences:
        raise RunDirError(
            "run_dir",
            f"{run_dir} holds another run (its config.yaml differs in {'; '.join(differences)}); "
            "a run is resumed with its own model and data settings: choose another run_dir",
        )


def _differences(prefix: str, saved: Any, given: Any) -> list[str]:
    """``key: saved X, now Y`` for each differing leaf of two nested settings dicts."""
    if isinstance(saved, dict) and isinstance(given, dict):
        out: list[str] = []
        for key in [*saved, *(k for k in given if k not in saved)]:
            out += _differences(f"{prefix}.{key}", saved.get(key), given.get(key))
        return out
    if saved == given or (isinstance(saved, list | tuple) and list(saved) == list(given or [])):
        return []
    return [f"{prefix}: saved {saved!r}, now {given!r}"]


def _acceptable(candidate: Path, settings: RunSettings, explicit: bool) -> bool:
    """Whether ``candidate`` can take the run now (raises for an explicit one that cannot)."""
    if explicit:
        choose_run_dir(candidate, explicit=True, resume=settings.resume)
        return True
    state = run_state(candidate)
    if state in ("finished", "occupied"):
        return False
    return not (state == "unfinished" and settings.resume == "false")


@contextmanager
def claimed_run_dir(settings: RunSettings) -> Iterator[RunSettings]:
    """Claim the run directory of ``settings`` for this process while the block runs.

    The directory (``settings.run_dir``) is claimed with :class:`~ontrack.io.OutputLock`
    before anything is written into it, and checked again under the claim: another process may
    have started, finished or changed it since :func:`choose_run_dir` looked. With an automatic
    name (``settings.auto_run_dir``) a directory that another process holds (or that it
    finished meanwhile) is passed over for the next free ``<name>-k`` (printed); with an
    explicit ``run_dir`` it is an error. The lock file is removed when the block ends, and the
    directory too if this call created it and nothing else was written into it. A DDP worker
    (rank > 0) claims nothing: rank 0 holds the claim for the whole run.

    Yields:
        ``settings`` with the claimed ``run_dir``.

    Raises:
        RunDirError: an explicit ``run_dir`` held by another process (named), or one that
            cannot take the run any more; a different run in an unfinished directory
            (:func:`check_same_run`).
    """
    if is_ddp_child():
        yield settings
        return
    base = settings.auto_run_dir
    explicit = base is None
    first = settings.run_dir
    candidates: Iterator[Path] = iter([first])
    if base is not None:
        suffix = first.name.removeprefix(base.name).removeprefix("-")
        start = int(suffix) if suffix.isdigit() else 1
        candidates = (
            base if k == 1 else base.with_name(f"{base.name}-{k}") for k in range(start, 10_000)
        )
    for candidate in candidates:
        if not _acceptable(candidate, settings, explicit):
            continue
        created = not candidate.exists()
        candidate.mkdir(parents=True, exist_ok=True)
        try:
            lock = OutputLock.acquire(candidate / LOCK_FILE, str(candidate))
        except OutputBusyError as exc:
            _remove_if_unused(candidate, created)
            if explicit:
                message = str(exc).replace("another output", "another run_dir")
                raise RunDirError("run_dir", message) from None
            print(f"{candidate}: another process trains there; next name", file=sys.stderr)
            continue
        try:
            if not _acceptable(candidate, settings, explicit):
                continue
            check_same_run(candidate, settings)
            remove_stale_temporaries(candidate)  # a checkpoint write of a killed run
            if candidate != first:
                print(f"this run: {candidate}", file=sys.stderr)
            yield replace(settings, run_dir=candidate)
            return
        finally:
            lock.release(remove=True)
            _remove_if_unused(candidate, created)
    raise RunDirError("run_dir", f"no free directory next to {first}")  # pragma: no cover


def _remove_if_unused(directory: Path, created: bool) -> None:
    """Remove a directory this process created for a claim when nothing was written into it."""
    if created:
        with suppress(OSError):  # not empty (the run wrote), or gone
            directory.rmdir()
