"""The scene-attack object of ``summary.json`` (``"attack"``) as typed records.

The layout is :mod:`ontrack.formats.evaluation.files`'s; the
:class:`~ontrack.formats.evaluation.summary.Summary` of an evaluation with ``--attack`` holds one
and reads and writes it with the rest of the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ontrack.formats.evaluation._fields import JsonObject, interval_dicts, read_interval
from ontrack.formats.evaluation.files import ATTACK_SUMMARY_KEY
from ontrack.formats.intervals import Interval

__all__ = ["AttackCounts", "AttackMetrics", "AttackSummary", "WorstCase"]


@dataclass(frozen=True)
class WorstCase:
    """A per-sample worst case over the attack's powers (``attack.worst_case.sor`` / ``hor``).

    Attributes:
        metric: the per_sample.parquet column it is computed from.
        all: bootstrap mean over samples of the maximum over every variant.
        per_kind: kind -> the same over the powers of that kind.
    """

    metric: str
    all: Interval
    per_kind: Mapping[str, Interval]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        return {
            "metric": self.metric,
            "all": self.all.to_dict(),
            "per_kind": interval_dicts(self.per_kind),
        }

    @classmethod
    def _read(cls, block: JsonObject) -> WorstCase:
        return cls(
            block.text("metric"),
            read_interval(block.child("all")),
            block.each("per_kind", read_interval),
        )


@dataclass(frozen=True)
class AttackMetrics:
    """``attack.metrics``: every metric per variant, per kind and over all variants.

    Attributes:
        overall: metric -> mean over samples of each sample's mean over every variant.
        per_kind: kind -> metric -> the same over that kind's variants.
        per_variant: ``"KIND:POWER"`` -> metric -> mean over the samples.
    """

    overall: Mapping[str, Interval]
    per_kind: Mapping[str, Mapping[str, Interval]]
    per_variant: Mapping[str, Mapping[str, Interval]]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        return {
            "overall": interval_dicts(self.overall),
            "per_kind": {k: interval_dicts(v) for k, v in self.per_kind.items()},
            "per_variant": {k: interval_dicts(v) for k, v in self.per_variant.items()},
        }

    @classmethod
    def _read(cls, block: JsonObject) -> AttackMetrics:
        def metrics(b: JsonObject) -> dict[str, Interval]:
            return {k: read_interval(b.child(k)) for k in b.value}

        return cls(metrics(block.child("overall")), block.each("per_kind", metrics),
                   block.each("per_variant", metrics))  # fmt: skip


@dataclass(frozen=True)
class AttackCounts:
    """``attack.counts``: variants, attacked rows and speed-corrected rows."""

    variants: int
    attacked_rows: int
    speed_corrected: int


@dataclass(frozen=True)
class AttackSummary:
    """``summary["attack"]`` of an evaluation with scene-attack variants.

    Attributes:
        variants: the variants as ``"KIND:POWER"`` labels, in the order asked.
        metrics: every metric per variant, per kind and overall.
        sor: worst-case SOR over powers (``sor.metric``: the column, the most probable
            mode's ``top_mode_offroad_point_rate``; a fraction).
        hor: worst-case HOR over powers (``top_mode_offroad_rate``; a fraction).
        counts: variants, attacked rows, speed-corrected rows.
    """

    variants: tuple[str, ...]
    metrics: AttackMetrics
    sor: WorstCase
    hor: WorstCase
    counts: AttackCounts

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        c = self.counts
        return {
            "variants": list(self.variants),
            "metrics": self.metrics.to_dict(),
            "worst_case": {"sor": self.sor.to_dict(), "hor": self.hor.to_dict()},
            "counts": {
                "variants": c.variants,
                "attacked_rows": c.attacked_rows,
                "speed_corrected": c.speed_corrected,
            },
        }

    @classmethod
    def from_dict(cls, value: Any, source: str = "attack summary") -> AttackSummary:
        """The record of a JSON object in the file's form (``source`` names it in errors)."""
        return cls._read(JsonObject(value, source, ATTACK_SUMMARY_KEY))

    @classmethod
    def _read(cls, block: JsonObject) -> AttackSummary:
        worst = block.child("worst_case")
        counts = block.child("counts")
        return cls(
            variants=block.strings("variants"),
            metrics=AttackMetrics._read(block.child("metrics")),
            sor=WorstCase._read(worst.child("sor")),
            hor=WorstCase._read(worst.child("hor")),
            counts=AttackCounts(
                counts.integer("variants"),
                counts.integer("attacked_rows"),
                counts.integer("speed_corrected"),
            ),
        )
