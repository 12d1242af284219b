"""The rows of each evaluation process, and their merge into the source's order.

Every row dict a process collects carries :data:`ORDER_COLUMN`: the sample's position in the
source (and, for scored rows, the variant's index). :class:`RankPart` is one process's rows as
Arrow tables; under DDP each process writes its part to ``OUT/<RANKS_DIR>/rank-<r>.*`` and rank
0 reads them back, a single process hands its part over in memory. :func:`merge_parts` sorts
the rows of every part into the source's order, so one process and ``N`` give the same tables.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ontrack._arrow import read_parquet
from ontrack.formats.predictions.av2 import Av2Submission
from ontrack.scoring.scores import per_sample_schema, rows_table

__all__ = ["ORDER_COLUMN", "RANKS_DIR", "RankPart", "merge_parts"]

#: The directory of the rank files inside the evaluation directory (removed after the merge).
RANKS_DIR = ".ranks"
#: The column (and sample ``extras`` key) holding a row's position in the source.
ORDER_COLUMN = "_order"


def _with_order(rows: list[dict[str, Any]], schema: pa.Schema, order_type: pa.DataType) -> pa.Table:
    table = rows_table(rows, schema)
    order = [o for part in rows for o in part[ORDER_COLUMN]]
    return table.append_column(ORDER_COLUMN, pa.array(order, type=order_type))


_PAIR = pa.struct([("sample", pa.int64()), ("variant", pa.int64())])


def _with_pair_order(rows: list[dict[str, Any]], schema: pa.Schema) -> pa.Table:
    table = rows_table(rows, schema)
    order = [{"sample": o, "variant": k} for part in rows for o, k in part[ORDER_COLUMN]]
    return table.append_column(ORDER_COLUMN, pa.array(order, type=_PAIR))


def _sort_pair_order(table: pa.Table) -> pa.Table:
    """Sort by (sample, variant) (a stable sort keeps the modes of a row in order)."""
    flat = table.column(ORDER_COLUMN).combine_chunks().flatten()
    table = table.append_column("_s", flat[0]).append_column("_v", flat[1])
    table = table.sort_by([("_s", "ascending"), ("_v", "ascending")])
    return table.drop_columns([ORDER_COLUMN, "_s", "_v"])


@dataclass(frozen=True)
class RankPart:
    """The rows of one process, each table with its ``_order`` column (position in the source)."""

    per_sample: pa.Table
    predictions: pa.Table
    attacked: pa.Table | None
    info: dict[str, Any]

    @staticmethod
    def from_rows(
        rows: list[dict[str, Any]],
        predictions: list[dict[str, Any]],
        attacked: list[dict[str, Any]],
        info: dict[str, Any],
    ) -> RankPart:
        """The part of the row dicts a process collected (each with its ``ORDER_COLUMN``)."""
        return RankPart(
            per_sample=_with_pair_order(rows, per_sample_schema()),
            predictions=_with_order(predictions, Av2Submission.schema(), pa.int64()),
            attacked=(
                _with_pair_order(attacked, Av2Submission.schema(attacked=True))
                if attacked
                else None
            ),
            info=info,
        )

    def write(self, ranks: Path, rank: int) -> None:
        """Write the part as ``ranks/rank-<rank>.*`` (atomically, file by file)."""
        from ontrack.io import atomic_write_bytes, atomic_write_json

        stem = ranks / f"rank-{rank:05d}"
        tables = {"per_sample": self.per_sample, "predictions": self.predictions}
        if self.attacked is not None:
            tables["attacked"] = self.attacked
        for kind, table in tables.items():
            atomic_write_bytes(Path(f"{stem}.{kind}.parquet"), partial(pq.write_table, table))
        atomic_write_json(Path(f"{stem}.json"), self.info)

    @staticmethod
    def read_all(ranks: Path) -> list[RankPart]:
        """Every part written to ``ranks``, by rank."""
        parts = []
        for info_file in sorted(ranks.glob("rank-*.json")):
            stem = str(info_file)[: -len(".json")]
            attacked = Path(f"{stem}.attacked.parquet")
            parts.append(
                RankPart(
                    per_sample=read_parquet(f"{stem}.per_sample.parquet"),
                    predictions=read_parquet(f"{stem}.predictions.parquet"),
                    attacked=read_parquet(attacked) if attacked.exists() else None,
                    info=json.loads(info_file.read_text()),
                )
            )
        return parts


def merge_parts(
    parts: Sequence[RankPart],
) -> tuple[pa.Table, pa.Table, pa.Table | None, dict[str, Any]]:
    """The parts' rows in the source's order, and their counts added up."""
    per = _sort_pair_order(pa.concat_tables([p.per_sample for p in parts]))
    pred = (
        pa.concat_tables([p.predictions for p in parts])
        .sort_by([(ORDER_COLUMN, "ascending")])
        .drop_columns([ORDER_COLUMN])
    )
    att_parts = [p.attacked for p in parts if p.attacked is not None]
    attacked = _sort_pair_order(pa.concat_tables(att_parts)) if att_parts else None
    modes: Counter[str] = Counter()
    for p in parts:
        modes.update({k: int(v) for k, v in p.info["mode_counts"].items()})
    merged = {
        "normalised_probabilities": sum(int(p.info["normalised_probabilities"]) for p in parts),
        "speed_corrected": sum(int(p.info["speed_corrected"]) for p in parts),
        "mode_counts": dict(sorted(modes.items())),
    }
    return per, pred, attacked, merged
