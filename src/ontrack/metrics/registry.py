"""The metric registry: one :class:`MetricSpec` per metric, every list of metrics derived from it.

Names are what configurations, result files and reports use; the registry's order is the order
of the per-sample result columns. :data:`METRICS`, :data:`MAP_METRICS`,
:data:`PER_MODE_METRICS` and :data:`PAPER_METRICS` are views of :data:`METRIC_REGISTRY`, so a
metric is described in one place: its function, its label and unit in reports, whether higher
is better, whether it reads the map, its per-mode form and whether it is a column of the
paper's Table I.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from ontrack.metrics import map_metrics as m
from ontrack.metrics.accuracy import min_ade_of, min_fde_of, miss_of
from ontrack.metrics.context import MetricContext, MetricFunction, MetricResult

__all__ = [
    "MAP_METRICS",
    "METRICS",
    "METRIC_REGISTRY",
    "PAPER_METRICS",
    "PER_MODE_METRICS",
    "MetricSpec",
    "metric_spec",
]


@dataclass(frozen=True)
class MetricSpec:
    """What the library knows about one metric.

    Attributes:
        name: registry name (``min_ade``), used by configurations, result files and reports.
        function: the per-sample value of a :class:`~ontrack.metrics.context.MetricContext`.
        label: column label in reports (``minADE``).
        unit: unit of the value (``m``, ``fraction``, ``metre-steps``).
        higher_is_better: True where a larger value is better (diversity), else False.
        needs_map: it reads the map, so it is defined only where ``map_valid`` holds.
        per_mode: the ``(B, M)`` per-mode value (summed over time, before the mean over modes),
            or None when the metric has no per-mode form.
        in_paper_table: a column of the paper's Table I.
        description: one sentence saying what the value is.
    """

    name: str
    function: MetricFunction
    label: str
    unit: str
    higher_is_better: bool
    needs_map: bool
    per_mode: MetricFunction | None
    in_paper_table: bool
    description: str


def _miss_final(ctx: MetricContext) -> MetricResult:
    return ctx.accuracy(lambda e: miss_of(e, ctx.config.miss_threshold, "final"))


def _miss_max(ctx: MetricContext) -> MetricResult:
    return ctx.accuracy(lambda e: miss_of(e, ctx.config.miss_threshold, "max"))


_SPECS = (
    MetricSpec(
        "min_ade",
        lambda c: c.accuracy(min_ade_of),
        "minADE",
        "m",
        higher_is_better=False,
        needs_map=False,
        per_mode=None,
        in_paper_table=True,
        description="Minimum over modes of the average displacement error.",
    ),
    MetricSpec(
        "min_fde",
        lambda c: c.accuracy(min_fde_of),
        "minFDE",
        "m",
        higher_is_better=False,
        needs_map=False,
        per_mode=None,
        in_paper_table=True,
        description="Minimum over modes of the error at the last valid ground-truth step.",
    ),
    MetricSpec(
        "miss_rate",
        _miss_final,
        "MR",
        "fraction",
        higher_is_better=False,
        needs_map=False,
        per_mode=None,
        in_paper_table=True,
        description="Fraction of samples whose best final error exceeds the miss threshold.",
    ),
    MetricSpec(
        "miss_rate_max",
        _miss_max,
        "MR (max)",
        "fraction",
        higher_is_better=False,
        needs_map=False,
        per_mode=None,
        in_paper_table=False,
        description="Fraction of samples where every mode's largest error exceeds the miss "
        "threshold (nuScenes).",
    ),
    MetricSpec(
        "brier_min_fde",
        lambda c: c.brier(),
        "brier-minFDE",
        "m",
        higher_is_better=False,
        needs_map=False,
        per_mode=None,
        in_paper_table=False,
        description="minFDE plus (1 - p)^2 for the probability p of the best-FDE mode.",
    ),
    MetricSpec(
        "offroad",
        m.offroad_metric,
        "Offroad",
        "metre-steps",
        higher_is_better=False,
        needs_map=True,
        per_mode=m.offroad_mode_values,
        in_paper_table=True,
        description="Paper-compatible offroad metric: the offroad loss per mode, mean over modes.",
    ),
    MetricSpec(
        "direction",
        m.direction_metric,
        "Direction",
        "metre-steps",
        higher_is_better=False,
        needs_map=True,
        per_mode=m.direction_mode_values,
        in_paper_table=True,
        description="Paper-compatible direction metric: the direction-consistency loss per "
        "mode (metres plus radians per step), mean over modes.",
    ),
    MetricSpec(
        "diversity",
        m.diversity_metric,
        "Diversity",
        "m",
        higher_is_better=True,
        needs_map=True,
        per_mode=None,
        in_paper_table=True,
        description="Paper-compatible diversity: sum over feasible mode pairs of their mean "
        "distance.",
    ),
    MetricSpec(
        "offroad_point_rate",
        m.offroad_point_rate,
        "Off-point rate",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode=None,
        in_paper_table=False,
        description="Fraction of predicted points off the road.",
    ),
    MetricSpec(
        "offroad_mode_rate",
        m.offroad_mode_rate,
        "Off-mode rate",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode=None,
        in_paper_table=False,
        description="Fraction of modes that leave the road.",
    ),
    MetricSpec(
        "top_mode_offroad_point_rate",
        m.top_mode_offroad_point_rate,
        "SOR",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode=None,
        in_paper_table=False,
        description="Fraction of the most probable mode's points off the road (the Scene "
        "Attack benchmark's SOR of one prediction).",
    ),
    MetricSpec(
        "top_mode_offroad_rate",
        m.top_mode_offroad_rate,
        "HOR",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode=None,
        in_paper_table=False,
        description="1 where some point of the most probable mode is off the road, else 0 (the "
        "Scene Attack benchmark's HOR of one prediction).",
    ),
    MetricSpec(
        "wrong_direction_rate",
        m.wrong_direction_rate,
        "Wrong-dir rate",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode=None,
        in_paper_table=False,
        description="Fraction of points against traffic (heading off by more than the yaw margin).",
    ),
)

#: Metric name -> :class:`MetricSpec`, in the order of the per-sample result columns.
METRIC_REGISTRY: Mapping[str, MetricSpec] = MappingProxyType({s.name: s for s in _SPECS})

#: Metric name -> function of the shared context (every metric of the registry).
METRICS: Mapping[str, MetricFunction] = MappingProxyType({s.name: s.function for s in _SPECS})

#: The metrics that read the map: not defined where ``compute_metrics``' ``map_valid`` is False.
MAP_METRICS: tuple[str, ...] = tuple(s.name for s in _SPECS if s.needs_map)

#: Metrics that also have a value per mode: name -> ``(B, M)`` values and validity (the mode's
#: loss value summed over time, before the mean over modes that :data:`METRICS` reports).
PER_MODE_METRICS: Mapping[str, MetricFunction] = MappingProxyType(
    {s.name: s.per_mode for s in _SPECS if s.per_mode is not None}
)

#: The paper's Table I columns, in its order.
PAPER_METRICS: tuple[str, ...] = tuple(s.name for s in _SPECS if s.in_paper_table)


def metric_spec(name: str) -> MetricSpec:
    """The registry's record of ``name``.

    Raises:
        ValueError: for an unknown name, listing the known ones.
    """
    try:
        return METRIC_REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"metric: unknown name {name!r}; known: {sorted(METRIC_REGISTRY)}"
        ) from None
