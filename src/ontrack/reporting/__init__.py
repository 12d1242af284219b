"""Reports of evaluation directories: the paper's Table I and II, with paired statistics.

:func:`build_report` reads nothing but what
:func:`~ontrack.formats.evaluation.reading.load_evaluation` returns and computes, per evaluation
and metric, the mean over the original-scene rows with a
percentile bootstrap interval (:func:`~ontrack.scoring.stats.bootstrap_mean`), and for every
evaluation but the baseline the relative change of each metric against the baseline, in percent,
with a **paired** bootstrap interval over the samples both evaluated
(:func:`~ontrack.scoring.stats.paired_change`; rows are matched on ``sample_id`` and the
attack columns). Evaluations of different sample sets are compared on their common samples
only, and the report says so in a note with the counts.

When some evaluation holds attacked rows (``attack_kind != "none"``) a Table II section follows:
Offroad on the original scenes and on the attacked ones (the plain mean over every attacked
row: all variants and samples, as the paper's Table II), optionally per attack kind or per
(kind, power). The statistics of the attacked Offroad resample whole samples, each sample's
attacked value being its mean over its variants (the estimate is then the mean over every
attacked row when every variant is defined): its interval, the attacked-vs-original change
(paired with the sample's original value) and the change against the baseline (paired with the
baseline's attacked value of the same sample).

For evaluations attacked under the ``s-attack`` protocol (the original Scene Attack benchmark)
the report also holds that benchmark's Table II (:mod:`~ontrack.reporting.worst_case`): SOR /
HOR of the most probable mode in %, on the original scenes and as each scene's worst case over
powers (over all kinds and per kind), averaged over scenes, with the paired change of the worst
case against the baseline.

:func:`render` writes a report as Markdown, CSV (one row per number, for machines) or LaTeX;
:func:`print_report` shows it as Rich tables.

The package's modules: :mod:`~ontrack.reporting.tables` (what a report holds),
:mod:`~ontrack.reporting.evaluations` (:func:`build_report`),
:mod:`~ontrack.reporting.across_seeds` (:func:`build_seed_report`),
:mod:`~ontrack.reporting.worst_case` (the s-attack Table II rows),
:mod:`~ontrack.reporting.render` (:func:`render`) and
:mod:`~ontrack.reporting.console` (:func:`print_report`).
"""

from __future__ import annotations

from ontrack.reporting.across_seeds import SeedGroup, build_seed_report
from ontrack.reporting.console import print_report
from ontrack.reporting.evaluations import build_report
from ontrack.reporting.render import render
from ontrack.reporting.tables import (
    COLUMNS,
    AttackRow,
    Check,
    CheckResult,
    Report,
    ReportFormat,
    ReportRow,
    WorstCaseRow,
)

__all__ = [
    "COLUMNS",
    "AttackRow",
    "Check",
    "CheckResult",
    "Report",
    "ReportFormat",
    "ReportRow",
    "SeedGroup",
    "WorstCaseRow",
    "build_report",
    "build_seed_report",
    "print_report",
    "render",
]
