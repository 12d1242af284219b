"""The metric registry: one :class:`MetricSpec` per metric, every list of metrics derived from it.

Names are what configurations, result files and reports use; the registry's order is the order
of the per-sample result columns. :data:`MAP_METRICS`, :data:`PAPER_METRICS` and, with the
functions, :data:`~ontrack.metrics.functional.METRICS` and
:data:`~ontrack.metrics.functional.PER_MODE_METRICS` are views of :data:`METRIC_REGISTRY`, so a
metric is described in one place: its function, its label and unit in reports, whether higher
is better, whether it reads the map, its per-mode form and whether it is a column of the
paper's Table I. The functions are named here and imported on first use, so that what only
reads the descriptions (``ontrack report``) does not load torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ontrack.metrics.context import MetricFunction

__all__ = [
    "MAP_METRICS",
    "METRIC_REGISTRY",
    "PAPER_METRICS",
    "MetricSpec",
    "metric_spec",
]


@dataclass(frozen=True)
class MetricSpec:
    """What the library knows about one metric.

    Attributes:
        name: registry name (``min_ade``), used by configurations, result files and reports.
        function_name: ``"module.function"`` under ``ontrack.metrics`` of the per-sample value
            of a :class:`~ontrack.metrics.context.MetricContext` (:attr:`function`).
        label: column label in reports (``minADE``).
        unit: unit of the value (``m``, ``fraction``, ``metre-steps``).
        higher_is_better: True where a larger value is better (diversity), else False.
        needs_map: it reads the map, so it is defined only where ``map_valid`` holds.
        per_mode_name: the same for the ``(B, M)`` per-mode value (summed over time, before the
            mean over modes), or None when the metric has no per-mode form (:attr:`per_mode`).
        in_paper_table: a column of the paper's Table I.
        description: one sentence saying what the value is.
    """

    name: str
    function_name: str
    label: str
    unit: str
    higher_is_better: bool
    needs_map: bool
    per_mode_name: str | None
    in_paper_table: bool
    description: str

    @property
    def function(self) -> MetricFunction:
        """The per-sample value of a :class:`~ontrack.metrics.context.MetricContext`."""
        return _load(self.function_name)

    @property
    def per_mode(self) -> MetricFunction | None:
        """The ``(B, M)`` per-mode value, or None."""
        return None if self.per_mode_name is None else _load(self.per_mode_name)


@cache
def _load(name: str) -> MetricFunction:
    """The function ``"module.function"`` names under ``ontrack.metrics`` (imported once).

    Every registry name is resolved by ``ontrack.metrics.functional``'s import (its
    ``METRICS``), so a misspelt one fails there, not at a metric's first use.
    """
    module, function = name.rsplit(".", 1)
    loaded: MetricFunction = getattr(importlib.import_module(f"ontrack.metrics.{module}"), function)
    return loaded


_SPECS = (
    MetricSpec(
        "min_ade",
        "accuracy_metrics.min_ade_metric",
        "minADE",
        "m",
        higher_is_better=False,
        needs_map=False,
        per_mode_name=None,
        in_paper_table=True,
        description="Minimum over modes of the average displacement error.",
    ),
    MetricSpec(
        "min_fde",
        "accuracy_metrics.min_fde_metric",
        "minFDE",
        "m",
        higher_is_better=False,
        needs_map=False,
        per_mode_name=None,
        in_paper_table=True,
        description="Minimum over modes of the error at the last valid ground-truth step.",
    ),
    MetricSpec(
        "miss_rate",
        "accuracy_metrics.miss_rate_metric",
        "MR",
        "fraction",
        higher_is_better=False,
        needs_map=False,
        per_mode_name=None,
        in_paper_table=True,
        description="Fraction of samples whose best final error exceeds the miss threshold.",
    ),
    MetricSpec(
        "miss_rate_max",
        "accuracy_metrics.miss_rate_max_metric",
        "MR (max)",
        "fraction",
        higher_is_better=False,
        needs_map=False,
        per_mode_name=None,
        in_paper_table=False,
        description="Fraction of samples where every mode's largest error exceeds the miss "
        "threshold (nuScenes).",
    ),
    MetricSpec(
        "brier_min_fde",
        "accuracy_metrics.brier_min_fde_metric",
        "brier-minFDE",
        "m",
        higher_is_better=False,
        needs_map=False,
        per_mode_name=None,
        in_paper_table=False,
        description="minFDE plus (1 - p)^2 for the probability p of the best-FDE mode.",
    ),
    MetricSpec(
        "offroad",
        "map_metrics.offroad_metric",
        "Offroad",
        "metre-steps",
        higher_is_better=False,
        needs_map=True,
        per_mode_name="map_metrics.offroad_mode_values",
        in_paper_table=True,
        description="Paper-compatible offroad metric: the offroad loss per mode, mean over modes.",
    ),
    MetricSpec(
        "direction",
        "map_metrics.direction_metric",
        "Direction",
        "metre-steps",
        higher_is_better=False,
        needs_map=True,
        per_mode_name="map_metrics.direction_mode_values",
        in_paper_table=True,
        description="Paper-compatible direction metric: the direction-consistency loss per "
        "mode (metres plus radians per step), mean over modes.",
    ),
    MetricSpec(
        "diversity",
        "map_metrics.diversity_metric",
        "Diversity",
        "m",
        higher_is_better=True,
        needs_map=True,
        per_mode_name=None,
        in_paper_table=True,
        description="Paper-compatible diversity: sum over feasible mode pairs of their mean "
        "distance.",
    ),
    MetricSpec(
        "offroad_point_rate",
        "map_metrics.offroad_point_rate",
        "Off-point rate",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode_name=None,
        in_paper_table=False,
        description="Fraction of predicted points off the road.",
    ),
    MetricSpec(
        "offroad_mode_rate",
        "map_metrics.offroad_mode_rate",
        "Off-mode rate",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode_name=None,
        in_paper_table=False,
        description="Fraction of modes that leave the road.",
    ),
    MetricSpec(
        "top_mode_offroad_point_rate",
        "map_metrics.top_mode_offroad_point_rate",
        "SOR",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode_name=None,
        in_paper_table=False,
        description="Fraction of the most probable mode's points off the road (the Scene "
        "Attack benchmark's SOR of one prediction).",
    ),
    MetricSpec(
        "top_mode_offroad_rate",
        "map_metrics.top_mode_offroad_rate",
        "HOR",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode_name=None,
        in_paper_table=False,
        description="1 where some point of the most probable mode is off the road, else 0 (the "
        "Scene Attack benchmark's HOR of one prediction).",
    ),
    MetricSpec(
        "wrong_direction_rate",
        "map_metrics.wrong_direction_rate",
        "Wrong-dir rate",
        "fraction",
        higher_is_better=False,
        needs_map=True,
        per_mode_name=None,
        in_paper_table=False,
        description="Fraction of points against traffic (heading off by more than the yaw margin).",
    ),
)

#: Metric name -> :class:`MetricSpec`, in the order of the per-sample result columns.
METRIC_REGISTRY: Mapping[str, MetricSpec] = MappingProxyType({s.name: s for s in _SPECS})

#: The metrics that read the map: not defined where ``compute_metrics``' ``map_valid`` is False.
MAP_METRICS: tuple[str, ...] = tuple(s.name for s in _SPECS if s.needs_map)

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
