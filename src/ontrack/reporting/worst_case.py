"""Table II of the s-attack protocol: the per-scene worst case over powers of SOR and HOR, in %.

The original Scene Attack benchmark scores one prediction per scene (here the most probable
mode: the ``top_mode_offroad_point_rate`` and ``top_mode_offroad_rate`` columns), takes per
scene the maximum over the powers of each kind and over every variant, and averages over the
scenes. :func:`worst_case_row` computes one evaluation's row from its per-sample rows, with
:func:`~ontrack.scoring.summary.per_sample_values` (what the summary's ``worst_case`` uses too).
"""

from __future__ import annotations

import numpy as np

from ontrack.formats.evaluation.reading import Evaluation
from ontrack.reporting._pairing import Bootstrap
from ontrack.reporting.tables import WorstCaseRow
from ontrack.scoring.stats import Interval, bootstrap_mean, paired_change
from ontrack.scoring.summary import WORST_CASE_METRICS, per_sample_values

__all__ = ["worst_case_row"]


def _percent(values: dict[object, float], kw: Bootstrap) -> Interval:
    return bootstrap_mean(100.0 * np.fromiter(values.values(), np.float64, len(values)), **kw)


def _worst(e: Evaluation, column: str, kind: str | None = None) -> dict[object, float]:
    """sample_id -> the sample's maximum of ``column`` over its attacked rows (of ``kind``)."""
    rows = ~e.original if kind is None else e.attack_kind == kind
    return per_sample_values(e.sample_id, e.values(column), rows, "max")


def worst_case_row(
    e: Evaluation, name: str, base: Evaluation | None, kw: Bootstrap
) -> WorstCaseRow:
    """One evaluation's row of the s-attack Table II (see :class:`WorstCaseRow`).

    Args:
        e: the evaluation (attacked under the s-attack protocol).
        name: its name in the report.
        base: the baseline evaluation (None for the baseline itself).
        kw: the report's bootstrap settings.
    """
    kinds = list(dict.fromkeys(e.attack_kind[~e.original]))
    row = WorstCaseRow(name=name)
    for key, column in WORST_CASE_METRICS.items():
        original = per_sample_values(e.sample_id, e.values(column), e.original, "max")
        row.original[key] = _percent(original, kw)
        worst = _worst(e, column)
        row.worst[key] = _percent(worst, kw)
        for kind in kinds:
            row.per_kind.setdefault(str(kind), {})[key] = _percent(_worst(e, column, kind), kw)
        if base is not None:
            theirs = _worst(base, column)
            paired = [s for s in theirs if s in worst]
            row.change[key] = paired_change(
                np.array([theirs[s] for s in paired], dtype=np.float64),
                np.array([worst[s] for s in paired], dtype=np.float64),
                **kw,
            )
    return row
