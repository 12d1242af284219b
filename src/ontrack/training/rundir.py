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
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ontrack.training.settings import ConfigError, ResumeMode

__all__ = [
    "FINISHED_FILE",
    "RunDirChoice",
    "RunDirError",
    "RunState",
    "choose_run_dir",
    "finished_summary",
    "is_ddp_child",
    "resumes",
    "run_name",
    "run_state",
]

#: Written last by a finished run (final metrics); its presence marks the run as finished.
FINISHED_FILE = "metrics.json"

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
    if (run_dir / "config.yaml").is_file():
        return "unfinished"
    return "new" if not any(run_dir.iterdir()) else "occupied"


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
    return (run_dir / "checkpoints" / "last.ckpt").is_file()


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
        raise RunDirError(
            "resume", f"resume=true but {run_dir / 'checkpoints' / 'last.ckpt'} does not exist"
        )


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
