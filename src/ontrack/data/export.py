"""``ontrack data export``: the samples of a source as one Parquet table in world coordinates.

One row per sample (the columns of
:data:`ontrack.formats.export.EXPORT_COLUMNS`, typed by
:func:`~ontrack.formats.export.export_schema`): its key,
the target's type (``VEHICLE``, ``PEDESTRIAN``, ...: the map metrics score vehicles only, see
:data:`ontrack.data.batch.MAP_TARGET_TYPES`), the world pose of its agent frame and the
target's history and ground-truth future in world coordinates. This is what another model
needs to predict exactly the samples that ``ontrack evaluate`` scores: the samples are
selected and their skips counted by :func:`ontrack.data.sources.load_samples`, as by
``data prepare``.

World coordinates are ``to_world`` of the sample's stored agent-frame values (float32 in the
agent frame, mapped back in float64), i.e. exactly the ground truth the evaluation compares
with. Steps that are not valid hold NaN and ``*_valid`` is False there. The table's schema
metadata (key :data:`~ontrack.formats.export.METADATA_KEY`) holds JSON with the source, the
sample settings and the skip counts.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pyarrow as pa

    from ontrack.data.cache import ReaderOptions, SourceFormat
    from ontrack.data.samples import AgentSample, SampleConfig
    from ontrack.data.sources import LoadedSamples

__all__ = ["ExportResult", "export_samples", "samples_table"]


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_samples` wrote.

    Attributes:
        path: the Parquet file.
        samples: rows written (one per sample).
        skipped: reason -> candidates of the source that did not become samples.
        listing_skipped: ``[source, reason, path]`` of files that were not read.
    """

    path: Path
    samples: int
    skipped: dict[str, int]
    listing_skipped: list[list[str]]


def _world(points: np.ndarray, valid: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    from ontrack.data.samples import to_world

    xy = to_world(points.astype(np.float64), origin, np.asarray(yaw, dtype=np.float64))
    return np.where(valid[:, None], xy, np.nan)


def samples_table(
    samples: Sequence[AgentSample], metadata: dict[str, Any] | None = None
) -> pa.Table:
    """The export table of ``samples`` (see the module docs).

    Args:
        samples: the samples.
        metadata: JSON-able metadata stored under the schema key
            :data:`~ontrack.formats.export.METADATA_KEY`.
    """
    import pyarrow as pa

    from ontrack.data.scene import OBJECT_TYPES
    from ontrack.formats.export import EXPORT_COLUMNS, METADATA_KEY, export_schema
    from ontrack.io import to_jsonable

    cols: dict[str, list[Any]] = {name: [] for name in EXPORT_COLUMNS}
    for s in samples:
        hist = _world(s.agent_position[0], s.agent_valid[0], s.origin, s.yaw)
        fut = _world(s.future, s.future_valid, s.origin, s.yaw)
        cols["sample_id"].append(s.sample_id)
        cols["scenario_id"].append(s.scenario_id)
        cols["track_id"].append(s.track_id)
        cols["timestamp"].append(s.timestamp)
        cols["dataset"].append(str(s.extras.get("source", "")))
        cols["map_name"].append(str(s.extras.get("map_name", "")))
        cols["target_type"].append(OBJECT_TYPES[int(s.agent_type[0])])
        cols["origin_x"].append(float(s.origin[0]))
        cols["origin_y"].append(float(s.origin[1]))
        cols["yaw"].append(float(s.yaw))
        cols["history_x"].append(hist[:, 0])
        cols["history_y"].append(hist[:, 1])
        cols["history_valid"].append(np.asarray(s.agent_valid[0], dtype=bool))
        cols["future_x"].append(fut[:, 0])
        cols["future_y"].append(fut[:, 1])
        cols["future_valid"].append(np.asarray(s.future_valid, dtype=bool))
    schema = export_schema()
    table = pa.table({f.name: pa.array(cols[f.name], type=f.type) for f in schema})
    if metadata is not None:
        table = table.replace_schema_metadata(
            {METADATA_KEY: json.dumps(to_jsonable(metadata), sort_keys=True).encode()}
        )
    return table


def export_samples(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: SampleConfig | None = None,
    *,
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
    limit: int | None = None,
) -> ExportResult:
    """Write the samples of ``source`` to a new Parquet file ``out``.

    Args:
        source: a raw source, a prepared cache directory or ``"synthetic:N[:SEED]"`` (see
            :func:`~ontrack.data.sources.load_samples`).
        out: the file to create; it must not exist (earlier results are never overwritten).
        config: sample settings for raw sources.
        format: force a raw source's format.
        options: reader options.
        limit: export only the first ``limit`` samples.

    Raises:
        FileExistsError: if ``out`` exists or another process is writing it
            (:func:`ontrack.io.claim_output_file`).
        FileNotFoundError, ValueError: for a source :func:`load_samples` cannot read.
    """
    import pyarrow.parquet as pq

    from ontrack.data.sources import load_samples
    from ontrack.io import claim_output_file

    target = Path(out)
    with claim_output_file(target, what=f"--out {target}") as publish:
        loaded: LoadedSamples = load_samples(
            source, config, format=format, options=options, limit=limit
        )
        skipped = dict(sorted(loaded.skipped.items()))
        table = samples_table(
            loaded.samples,
            {
                "source": str(source),
                "sample_config": loaded.config.to_dict(),
                "samples": len(loaded.samples),
                "skipped": skipped,
                "listing_skipped": loaded.listing_skipped,
                "map_undefined": dict(sorted(loaded.map_undefined.items())),
            },
        )
        publish(lambda f: pq.write_table(table, f))
    return ExportResult(target, len(loaded.samples), skipped, loaded.listing_skipped)
