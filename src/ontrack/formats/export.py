"""The file of ``ontrack data export``: the samples of a source as one Parquet table.

One row per sample, world frame (metres, radians), in the columns of :data:`EXPORT_COLUMNS`
with the Arrow types of :func:`export_schema`: the :data:`KEY_COLUMNS`, the map name, the
target's type (``VEHICLE``, ``PEDESTRIAN``, ...), the agent frame's world pose (``origin_x``,
``origin_y`` metres, ``yaw`` radians) and the target's history (``H`` steps up to and including
the current one) and ground-truth future (``T`` steps) in world coordinates as list<float64>
columns with list<bool> validity (invalid steps hold NaN). The schema metadata (key
:data:`METADATA_KEY`) holds JSON with the source, the sample settings and the skip counts.

The table is written by :mod:`ontrack.data.export`; another model predicts its rows and hands
back a prediction file (:mod:`ontrack.formats.predictions`) keyed by the same columns.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["EXPORT_COLUMNS", "KEY_COLUMNS", "METADATA_KEY", "export_schema"]

#: Columns that identify a sample (``sample_id`` is unique within a source): the first columns
#: of the export, and the key of every row of an evaluation's per-sample table.
KEY_COLUMNS = ("sample_id", "scenario_id", "track_id", "timestamp", "dataset")

#: Columns of ``ontrack data export``, in order (one row per sample, see the module docs).
EXPORT_COLUMNS = (
    *KEY_COLUMNS,
    "map_name",
    "target_type",
    "origin_x",
    "origin_y",
    "yaw",
    "history_x",
    "history_y",
    "history_valid",
    "future_x",
    "future_y",
    "future_valid",
)

#: Key of the schema metadata that holds the export's JSON (source, settings, skip counts).
METADATA_KEY = b"ontrack"


def export_schema() -> pa.Schema:
    """The Arrow schema of the export: :data:`EXPORT_COLUMNS` with their types (no metadata)."""
    import pyarrow as pa

    floats = pa.list_(pa.float64())
    bools = pa.list_(pa.bool_())
    strings = ("sample_id", "scenario_id", "track_id", "dataset", "map_name", "target_type")
    types = {name: pa.string() for name in strings}
    types.update({name: pa.float64() for name in ("timestamp", "origin_x", "origin_y", "yaw")})
    types.update({name: floats for name in ("history_x", "history_y", "future_x", "future_y")})
    types.update({name: bools for name in ("history_valid", "future_valid")})
    return pa.schema([pa.field(name, types[name]) for name in EXPORT_COLUMNS])
