"""The tables of an evaluation directory: the per-sample schema and the row dicts' table.

:func:`~ontrack.scoring.scores.score_batch` returns row dicts (column -> a list, a numpy array
or an Arrow array); :func:`rows_table` concatenates them into a table of
:func:`per_sample_schema` (or, for the predictions, of :func:`predictions_schema`, the schema
:class:`~ontrack.formats.predictions.av2.Av2Submission` writes).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pyarrow as pa

from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    ATTACK_SPEED_SCALE_COLUMN,
    KEY_COLUMNS,
    NUM_MODES_COLUMN,
    PER_MODE_COLUMNS,
)
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.metrics.registry import METRIC_REGISTRY

__all__ = [
    "METRIC_NAMES",
    "PER_MODE_METRICS_SCORED",
    "per_sample_schema",
    "predictions_schema",
    "rows_table",
]

#: Every metric of the registry, in registry order: the metric columns of per_sample.parquet.
METRIC_NAMES: tuple[str, ...] = tuple(METRIC_REGISTRY)

#: Metrics with per-mode columns (``f"{name}_per_mode"``, :data:`PER_MODE_COLUMNS`).
PER_MODE_METRICS_SCORED = tuple(c.removesuffix("_per_mode") for c in PER_MODE_COLUMNS)
assert all(METRIC_REGISTRY[n].per_mode_name is not None for n in PER_MODE_METRICS_SCORED)


def per_sample_schema() -> pa.Schema:
    """The Arrow schema of per_sample.parquet."""
    fields: list[pa.Field] = [
        pa.field("sample_id", pa.string()),
        pa.field("scenario_id", pa.string()),
        pa.field("track_id", pa.string()),
        pa.field("timestamp", pa.float64()),
        pa.field("dataset", pa.string()),
        pa.field("attack_kind", pa.string()),
        pa.field("attack_power", pa.float64()),
    ]
    assert [f.name for f in fields] == [*KEY_COLUMNS, *ATTACK_COLUMNS]
    fields.append(pa.field(ATTACK_SPEED_SCALE_COLUMN, pa.float64()))
    fields += [pa.field(name, pa.float64()) for name in METRIC_NAMES]
    fields += [pa.field(c, pa.list_(pa.float64())) for c in PER_MODE_COLUMNS]
    fields.append(pa.field(NUM_MODES_COLUMN, pa.int64()))
    return pa.schema(fields)


def predictions_schema() -> pa.Schema:
    """The Arrow schema of predictions.parquet (:meth:`Av2Submission.schema`)."""
    return Av2Submission.schema()


def rows_table(rows: Sequence[Mapping[str, Any]], schema: pa.Schema) -> pa.Table:
    """Concatenate row dicts (of :func:`~ontrack.scoring.scores.score_batch`) into one table.

    The table has ``schema``. A column of a part may be a list, a numpy array or an Arrow
    array; each part becomes one chunk of the table's columns (no copy through Python objects).
    """
    columns = {
        f.name: pa.chunked_array([_as_arrow(part[f.name], f.type) for part in rows], f.type)
        for f in schema
    }
    return pa.table(columns, schema=schema)


def _as_arrow(values: Any, type: pa.DataType) -> pa.Array:
    if isinstance(values, pa.Array):
        return values if values.type == type else values.cast(type)
    return pa.array(values, type=type)
