"""The study directory: where a study keeps its record, runs, evaluations and reports.

::

    study.json                 what was asked (settings; checked on every rerun)
    runs/<slug>/               one training run each (``ontrack train``'s run directory)
    evaluations/<slug>/        one evaluation directory each (``ontrack evaluate``'s layout)
    report.md, report.csv      the report (fresh names ``report-2.md``, ... on a rerun that
                               evaluated something new)
    curve.png                  the loss-weight figure, when the spec asks for it

The layout is fixed so that finished runs can be copied from one study directory to another
and adopted there. The files inside a run directory are named by
:mod:`ontrack.training.rundir`, those inside an evaluation directory by
:mod:`ontrack.formats.evaluation.files`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ontrack.formats.evaluation.files import SUMMARY_FILE
from ontrack.training.rundir import CONFIG_FILE, FINISHED_FILE, LAST_CHECKPOINT

__all__ = ["STUDY_FILE", "StudyLayout", "latest_numbered", "next_free"]

#: The record of what a study directory was asked to hold.
STUDY_FILE = "study.json"


@dataclass(frozen=True)
class StudyLayout:
    """The paths of one study directory (module docstring); nothing is created here."""

    root: Path

    @property
    def record(self) -> Path:
        """``study.json``."""
        return self.root / STUDY_FILE

    @property
    def runs(self) -> Path:
        """The directory of the training runs."""
        return self.root / "runs"

    @property
    def evaluations(self) -> Path:
        """The directory of the evaluation directories."""
        return self.root / "evaluations"

    def run_dir(self, slug: str) -> Path:
        """The training run directory of run ``slug``."""
        return self.runs / slug

    def run_config(self, slug: str) -> Path:
        """The configuration run ``slug`` trained with."""
        return self.run_dir(slug) / CONFIG_FILE

    def run_metrics(self, slug: str) -> Path:
        """The final metrics of run ``slug`` (present once it finished)."""
        return self.run_dir(slug) / FINISHED_FILE

    def checkpoint(self, slug: str) -> Path:
        """The final (or, while training, the resumable) checkpoint of run ``slug``."""
        return self.run_dir(slug) / LAST_CHECKPOINT

    def finished(self, slug: str) -> bool:
        """True once run ``slug`` has finished training (its metrics and checkpoint exist)."""
        return self.run_metrics(slug).is_file() and self.checkpoint(slug).is_file()

    def evaluation(self, slug: str) -> Path:
        """The evaluation directory of run ``slug``."""
        return self.evaluations / slug

    def evaluated(self, slug: str) -> bool:
        """True once the evaluation of run ``slug`` is complete (it is renamed into place)."""
        return (self.evaluation(slug) / SUMMARY_FILE).is_file()

    def partial_evaluation(self, slug: str) -> Path:
        """Where this process writes the evaluation of ``slug`` before renaming it in place."""
        return self.evaluations / f".{slug}.partial-{os.getpid()}"


def next_free(path: Path) -> Path:
    """``path`` if it does not exist, else the first free ``stem-2.suffix``, ``stem-3...``."""
    if not path.exists():
        return path
    n = 2
    while (candidate := path.with_name(f"{path.stem}-{n}{path.suffix}")).exists():
        n += 1
    return candidate


def latest_numbered(path: Path) -> Path | None:
    """The last of ``path``, ``stem-2.suffix``, ... that :func:`next_free` handed out."""
    if not path.exists():
        return None
    n = 2
    while (candidate := path.with_name(f"{path.stem}-{n}{path.suffix}")).exists():
        path, n = candidate, n + 1
    return path
