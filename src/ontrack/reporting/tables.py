"""What a report holds: the rows of the paper's Table I and II, acceptance checks, column labels.

Numbers only: :func:`~ontrack.reporting.build_report` and
:func:`~ontrack.reporting.build_seed_report` fill them,
:func:`~ontrack.reporting.render` formats them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ontrack.metrics import PAPER_METRICS, metric_spec
from ontrack.reporting.paper import PaperDataset
from ontrack.scoring.stats import Interval

ReportFormat = Literal["md", "csv", "tex"]
AttackDetail = Literal["none", "kind", "power"]

#: The report's metric columns in order: the paper's Table I, then our readable rates (where
#: some evaluation defines them). Only the order is a fact of the report; the labels are the
#: metric registry's (:data:`ontrack.metrics.METRIC_REGISTRY`).
COLUMN_ORDER = (
    *PAPER_METRICS,
    "brier_min_fde",
    "miss_rate_max",
    "offroad_point_rate",
    "offroad_mode_rate",
    "top_mode_offroad_point_rate",
    "top_mode_offroad_rate",
    "wrong_direction_rate",
)
#: The manoeuvre coverage a training run validates with (not a metric of the registry: it needs
#: the manoeuvre endpoints that synthetic scenes carry).
_COVERAGE_LABELS = {"maneuver_coverage": "Coverage", "maneuver_coverage_multi": "Coverage (multi)"}
#: Metric -> column label, in :data:`COLUMN_ORDER` and then the coverage columns.
COLUMNS: dict[str, str] = {m: metric_spec(m).label for m in COLUMN_ORDER} | _COVERAGE_LABELS


@dataclass
class ReportRow:
    """One evaluation's row of Table I.

    Attributes:
        name: the evaluation's (unique) name in the report.
        samples: original-scene rows it holds.
        values: metric -> mean with its bootstrap interval over its own samples.
        change: metric -> relative change against the baseline (%), paired over the common
            samples; empty for the baseline itself.
        paired: samples both this evaluation and the baseline evaluated.
        seeds: (reports across seeds) training seeds of the row; ``values`` and ``change`` are
            then means across seeds with Student-t intervals, ``samples`` the smallest
            per-seed sample count.
        against: (reports across seeds) the row it is compared with; None: the baseline.
        pooled: (reports across seeds) metric -> relative change (%) with the paired bootstrap
            interval over the (seed, sample) pairs both rows evaluated.
    """

    name: str
    samples: int
    values: dict[str, Interval]
    change: dict[str, Interval] = field(default_factory=dict)
    paired: int = 0
    seeds: int = 0
    against: str | None = None
    pooled: dict[str, Interval] = field(default_factory=dict)


@dataclass
class AttackRow:
    """One evaluation's row of Table II (Offroad).

    Attributes:
        name: the evaluation's name.
        original: Offroad on the original scenes.
        attacked: Offroad over the attacked rows (per-sample means over the variants, resampled
            by sample).
        increase: attacked vs original (%), paired per sample.
        change: attacked Offroad against the baseline's (%), paired per sample (each sample's
            mean over its variants); None for the baseline.
        detail: column label -> attacked Offroad of that kind (or kind and power).
        pooled: (reports across seeds) ``change`` as a paired bootstrap over the (seed, sample)
            pairs; ``original``, ``attacked``, ``increase`` and ``change`` are then means
            across seeds with Student-t intervals.
    """

    name: str
    original: Interval
    attacked: Interval
    increase: Interval
    change: Interval | None
    detail: dict[str, Interval] = field(default_factory=dict)
    pooled: Interval | None = None


@dataclass
class WorstCaseRow:
    """One evaluation's row of the s-attack protocol's Table II (the original benchmark's).

    Keys ``"sor"`` and ``"hor"`` (:data:`~ontrack.scoring.summary.WORST_CASE_METRICS`): SOR
    (fraction of the most probable mode's points off the road) and HOR (1 if any is), in %.

    Attributes:
        name: the evaluation's name.
        original: key -> mean over samples on the original scenes (%).
        worst: key -> mean over samples of each sample's maximum over every attacked variant
            (%), resampled by sample.
        per_kind: kind -> key -> the same over the powers of that kind (%).
        change: key -> relative change (%) of ``worst`` against the baseline's, paired per
            sample; empty for the baseline.
    """

    name: str
    original: dict[str, Interval] = field(default_factory=dict)
    worst: dict[str, Interval] = field(default_factory=dict)
    per_kind: dict[str, dict[str, Interval]] = field(default_factory=dict)
    change: dict[str, Interval] = field(default_factory=dict)


@dataclass(frozen=True)
class Check:
    """An acceptance target on a row's change against its baseline, in %.

    The change compared is the across-seed one (mean of the per-seed paired changes, Student-t
    interval): its ``estimate`` unless ``compare`` names an end of the interval. "Offroad not
    higher than the control's (the interval includes 0 or lies below)" is
    ``change_at_most=0, compare="low"``.

    Attributes:
        row: slug of the row.
        metric: a Table I metric (registry name), or ``offroad_attacked`` (Table II: attacked
            Offroad against the baseline's).
        change_at_most: pass when the compared number is at most this (%).
        change_at_least: pass when it is at least this (%).
        compare: ``"estimate"``, ``"low"`` or ``"high"``.
    """

    row: str
    metric: str
    change_at_most: float | None = None
    change_at_least: float | None = None
    compare: Literal["estimate", "low", "high"] = "estimate"

    def target(self) -> str:
        """The target as text, e.g. ``"estimate <= -50%"``."""
        parts = []
        if self.change_at_most is not None:
            parts.append(f"{self.compare} <= {self.change_at_most:+g}%")
        if self.change_at_least is not None:
            parts.append(f"{self.compare} >= {self.change_at_least:+g}%")
        return " and ".join(parts)


@dataclass(frozen=True)
class CheckResult:
    """A check's outcome.

    Attributes:
        check: the check.
        name: the row's name.
        against: the name of the row it is compared with.
        change: the across-seed change (None when the row or metric has none).
        passed: True / False, or None when the change is undefined (reported as n/a).
    """

    check: Check
    name: str
    against: str
    change: Interval | None
    passed: bool | None


@dataclass
class Report:
    """Everything a report shows (numbers only; :func:`render` formats them).

    Attributes:
        baseline: name of the baseline evaluation.
        metrics: the Table I metrics shown, in order.
        rows: Table I rows, the baseline first.
        notes: what a reader must know (sample sets that differ, missing metrics).
        attack_rows: Table II rows (empty when no evaluation holds attacked rows).
        worst_case_rows: the s-attack protocol's Table II rows (SOR / HOR worst case over
            powers, %; empty for the other protocols and for reports across seeds).
        paper: the paper's dataset shown side by side, if any.
        attack_protocol: what the attack of Table II warped (``ontrack.attack.AttackProtocol``;
            None without Table II).
        confidence: the intervals' level.
        across_seeds: rows are means across training seeds
            (:func:`~ontrack.reporting.build_seed_report`).
        checks: acceptance checks and their outcomes (reports across seeds).
        title: heading of the report.
    """

    baseline: str
    metrics: list[str]
    rows: list[ReportRow]
    notes: list[str] = field(default_factory=list)
    attack_rows: list[AttackRow] = field(default_factory=list)
    worst_case_rows: list[WorstCaseRow] = field(default_factory=list)
    paper: PaperDataset | None = None
    attack_protocol: str | None = None
    confidence: float = 0.95
    across_seeds: bool = False
    checks: list[CheckResult] = field(default_factory=list)
    title: str | None = None
