"""The Argoverse 2 submission Parquet (plus ontrack's optional ``sample_id`` key column).

One row per mode, world frame (metres): ``scenario_id``, ``track_id``, ``probability``,
``predicted_trajectory_x`` and ``predicted_trajectory_y`` (lists of ``T`` numbers; see
:data:`~ontrack.formats.evaluation.files.AV2_SUBMISSION_COLUMNS`). An optional ``sample_id``
column keys sliding windows of logs (several samples share a ``(scenario_id, track_id)``
there). The format does not order its rows: the rows of one key are its modes wherever they are
in the file. ontrack writes this format with ``sample_id`` for the predictions of an evaluation
directory (:data:`~ontrack.formats.evaluation.files.PREDICTIONS_FILE`, and with the
:data:`~ontrack.formats.evaluation.files.ATTACK_COLUMNS` for
:data:`~ontrack.formats.evaluation.files.ATTACKED_PREDICTIONS_FILE`): :class:`Av2Submission` is
the one object that writes and reads it.

Types, checked before any row is read (:meth:`Av2Submission.from_file`): a trajectory is a list
of numbers, a probability a number, a key a string or an integer; a boolean or a string where a
number belongs is an error naming the column. The rows are checked by
:meth:`Av2Submission.validate` (see :mod:`ontrack.formats.predictions._modes`): a null key, a
null value or a trajectory of another length than the file's most common valid one leaves the
row's key out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ontrack._arrow import arrow_numpy, read_parquet
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    AV2_SUBMISSION_COLUMNS,
    SAMPLE_ID_COLUMN,
    variant_label,
)
from ontrack.formats.predictions._av2_rows import (
    WINDOWS_HINT,
    X_COLUMN,
    Y_COLUMN,
    FloatLists,
    Keys,
    check_schema,
    points,
    row_keys,
    row_problems,
)
from ontrack.formats.predictions._modes import (
    RowModes,
    group_modes,
    most_common_steps,
    rows_label,
)
from ontrack.formats.predictions.entries import (
    TRAJECTORY_FIELDS,
    PredictionEntry,
    PredictionFile,
    PredictionFormat,
    SampleModes,
)
from ontrack.formats.predictions.problems import PredictionFileError, ProblemLog

if TYPE_CHECKING:
    import os

    import pyarrow as pa

__all__ = ["Av2Submission"]

_X, _Y = X_COLUMN, Y_COLUMN


@dataclass(frozen=True)
class Av2Submission:
    """An Argoverse 2 submission Parquet as an Arrow table, one row per mode (module docs).

    Build one from a file (:meth:`from_file`) or from modes (:meth:`columns`, the table of
    :meth:`schema`), write it with :meth:`to_file`, validate its rows into entries to score
    (:meth:`validate`) or read the modes of each sample in the order of the file
    (:meth:`by_sample`).

    Attributes:
        table: the columns of :data:`~ontrack.formats.evaluation.files.AV2_SUBMISSION_COLUMNS`,
            optionally ``sample_id`` (and the attack columns of an attacked predictions file).
        path: the file it was read from (None for a table built in memory); messages name it.
    """

    table: pa.Table
    path: Path | None = None

    format: ClassVar[PredictionFormat] = "av2-parquet"
    suffixes: ClassVar[tuple[str, ...]] = (".parquet", ".pq")

    @property
    def source(self) -> Path:
        """The file, as messages name it (``<table>`` for one built in memory)."""
        return self.path if self.path is not None else Path("<table>")

    @staticmethod
    def schema(*, attacked: bool = False) -> pa.Schema:
        """The Arrow schema ontrack writes: the submission columns, then ``sample_id``.

        Args:
            attacked: add the attack columns (``attack_kind`` string, ``attack_power``
                float64), as :data:`~ontrack.formats.evaluation.files.ATTACKED_PREDICTIONS_FILE`
                has them.
        """
        import pyarrow as pa

        fields = [
            pa.field("scenario_id", pa.string()),
            pa.field("track_id", pa.string()),
            pa.field("probability", pa.float64()),
            pa.field(_X, pa.list_(pa.float64())),
            pa.field(_Y, pa.list_(pa.float64())),
            pa.field(SAMPLE_ID_COLUMN, pa.string()),
        ]
        if attacked:
            fields += [pa.field(ATTACK_COLUMNS[0], pa.string())]
            fields += [pa.field(ATTACK_COLUMNS[1], pa.float64())]
        return pa.schema(fields)

    @staticmethod
    def columns(
        world: NDArray[np.float64],
        probabilities: NDArray[np.float64],
        mode_valid: NDArray[np.bool_],
        keys: Mapping[str, Sequence[str]],
    ) -> dict[str, Any]:
        """The rows of predicted modes, column by column, in the order of :meth:`schema`.

        Args:
            world: ``(B, M, T, 2)`` world coordinates, metres.
            probabilities: ``(B, M)``.
            mode_valid: ``(B, M)`` modes that exist.
            keys: ``scenario_id``, ``track_id`` and ``sample_id`` -> ``B`` values each.

        Returns:
            Column -> values: one row per valid mode, sample by sample, modes in order; the
            trajectories as Arrow list arrays (no copy through Python floats).
        """
        import pyarrow as pa

        sample, mode = np.nonzero(mode_valid)  # row-major: samples in order, modes in order
        steps = world.shape[2]
        offsets = pa.array(np.arange(len(sample) + 1, dtype=np.int32) * steps)
        chosen = world[sample, mode]  # (rows, T, 2)

        def pick(name: str) -> list[str]:
            values = keys[name]
            return [values[i] for i in sample.tolist()]

        def trajectory(axis: int) -> pa.Array:
            flat = np.ascontiguousarray(chosen[..., axis]).reshape(-1)
            return pa.ListArray.from_arrays(offsets, pa.array(flat))

        columns: dict[str, Any] = {
            "scenario_id": pick("scenario_id"),
            "track_id": pick("track_id"),
            "probability": probabilities[sample, mode].astype(np.float64),
            _X: trajectory(0),
            _Y: trajectory(1),
            SAMPLE_ID_COLUMN: pick(SAMPLE_ID_COLUMN),
        }
        assert tuple(columns) == (*AV2_SUBMISSION_COLUMNS, SAMPLE_ID_COLUMN)
        return columns

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> Av2Submission:
        """Read the file's columns, checked (their types) before any row is read.

        Reads the submission columns, ``sample_id`` and the attack columns when the file has
        them (and nothing else).

        Raises:
            PredictionFileError: for a file that is not Parquet, a missing column or a column
                of the wrong type (naming the file and the column).
        """
        import pyarrow.parquet as pq

        p = Path(path)
        try:
            schema = pq.read_schema(p)
        except Exception as exc:
            raise PredictionFileError(f"{p}: cannot read as Parquet: {exc}") from exc
        check_schema(p, schema)
        optional = [SAMPLE_ID_COLUMN, *ATTACK_COLUMNS]
        columns = [*AV2_SUBMISSION_COLUMNS, *(c for c in optional if c in schema.names)]
        try:
            table = read_parquet(p, columns)
        except Exception as exc:
            raise PredictionFileError(f"{p}: cannot read as Parquet: {exc}") from exc
        return cls(table, p)

    def to_file(self, path: str | os.PathLike[str]) -> None:
        """Write the table as Parquet, atomically (a temporary file renamed into place).

        The caller owns ``path`` (a claimed output directory, or
        :func:`ontrack.io.claim_output_file`).
        """
        import pyarrow.parquet as pq

        from ontrack.io import atomic_write_bytes

        table = self.table
        atomic_write_bytes(Path(path), lambda f: pq.write_table(table, f))

    def validate(self, horizon: int, problems: ProblemLog) -> PredictionFile:
        """Check, key, de-duplicate and order the rows into entries (module docs).

        Args:
            horizon: the samples' future steps; trajectories have ``horizon`` points or a
                divisor of it (the most common valid length of the file; other lengths are
                malformed).
            problems: where malformed rows are counted (or raised with ``strict``).

        Raises:
            PredictionFileError: for a file without rows or without a usable trajectory
                length, and (``strict``) for any malformed row.
        """
        import pyarrow as pa

        path, table = self.source, self.table
        if table.num_rows == 0:
            raise PredictionFileError(f"no predictions in {path}: the file has no rows")
        xs, ys = FloatLists.of(table, _X), FloatLists.of(table, _Y)
        prob_col = table.column("probability").cast(pa.float64())
        prob = arrow_numpy(prob_col).astype(np.float64)
        prob_null = arrow_numpy(prob_col.is_null())
        keyed = row_keys(path, table, problems)
        lengths = np.concatenate([xs.lengths, ys.lengths])
        steps = most_common_steps([int(v) for v in lengths if v >= 0], horizon, path)
        unusable = row_problems(xs, ys, prob_null, steps)
        good = np.ones(table.num_rows, dtype=bool)
        good[list(unusable)] = False
        good &= keyed.group >= 0
        traj = points(xs, ys, good, steps)
        return self._entries(keyed, traj, prob, unusable, steps, problems)

    def _entries(
        self,
        keyed: Keys,
        traj: NDArray[np.float64],
        prob: NDArray[np.float64],
        unusable: dict[int, tuple[int, str, str]],
        steps: int,
        problems: ProblemLog,
    ) -> PredictionFile:
        """The entries of the keyed rows (the rows without a key were counted already)."""
        path, group = self.source, keyed.group
        rows = np.flatnonzero(group >= 0)
        rows_of: dict[int, list[int]] = {}
        for row in rows.tolist():
            rows_of.setdefault(int(group[row]), []).append(row)
        index = {row: j for j, row in enumerate(rows.tolist())}
        modes = RowModes(
            group=group[rows],
            trajectories=traj[rows],
            probabilities=prob[rows],
            problems={index[r]: p for r, p in unusable.items() if r in index},
            row_name=lambda j: f"row {rows[j]}",
            group_where=lambda g: rows_label(rows_of[g]),
            group_label=lambda g: keyed.labels[g],
            trajectory_field=TRAJECTORY_FIELDS[self.format],
            probability_field="probability",
            duplicate_reason="duplicate row",
            too_many_hint=lambda g: WINDOWS_HINT if keyed.keys[g][0] == "scenario_track" else "",
        )
        entries: list[PredictionEntry] = []
        for gm in group_modes(path, modes, problems):
            problems.normalised += gm.normalised
            entries.append(
                PredictionEntry(
                    keyed.keys[gm.group],
                    keyed.labels[gm.group],
                    rows_label(rows_of[gm.group]),
                    gm.trajectories,
                    gm.probabilities,
                )
            )
        return PredictionFile(path, self.format, entries, len(group), len(keyed.keys), steps)

    def by_sample(
        self,
        sample_ids: Sequence[str] | None = None,
        attack: tuple[str, float] | None = None,
    ) -> dict[str, SampleModes]:
        """The modes of each sample in the order of the file, keyed by ``sample_id``.

        This is how the predictions of an evaluation directory are drawn: the model's modes
        in its order, not :meth:`validate`'s canonical one, and no value is checked.

        Args:
            sample_ids: only these samples (all when None).
            attack: only the rows of this scene-attack variant ``(kind, power)`` (the file
                must have the attack columns).

        Returns:
            sample_id -> its modes (a null probability is NaN).

        Raises:
            PredictionFileError: for a missing ``sample_id`` or attack column, no row of the
                attack variant, a null trajectory, x and y of different lengths or modes of one
                sample of different lengths (naming the file and the sample).
        """
        import pyarrow as pa
        import pyarrow.compute as pc

        path, table = self.source, self.table
        needed = [SAMPLE_ID_COLUMN, *(ATTACK_COLUMNS if attack is not None else ())]
        for name in needed:
            if name not in table.column_names:
                raise PredictionFileError(
                    f"{path}: column {name!r} is missing (has: {', '.join(table.column_names)})"
                )
        if attack is not None:
            kind, power = attack
            chosen = pc.and_(
                pc.equal(table.column(ATTACK_COLUMNS[0]), kind),
                pc.equal(table.column(ATTACK_COLUMNS[1]), float(power)),
            )
            table = table.filter(chosen)
            if table.num_rows == 0:
                raise PredictionFileError(
                    f"{path}: no predictions for the attack variant {variant_label(kind, power)}"
                )
        if sample_ids is not None:
            wanted = pa.array(list(sample_ids), type=pa.string())
            table = table.filter(pc.is_in(table.column(SAMPLE_ID_COLUMN), wanted))
        return _group_by_sample(path, table)


def _group_by_sample(path: Path, table: pa.Table) -> dict[str, SampleModes]:
    """sample_id -> its rows' modes, in the order of the rows."""
    ids = table.column(SAMPLE_ID_COLUMN).to_pylist()
    xs = table.column(_X).to_pylist()
    ys = table.column(_Y).to_pylist()
    probs = table.column("probability").to_pylist()
    grouped: dict[str, tuple[list[NDArray[np.float64]], list[float]]] = {}
    for sid, x, y, p in zip(ids, xs, ys, probs, strict=True):
        modes, ps = grouped.setdefault(str(sid), ([], []))
        if x is None or y is None:
            name = _X if x is None else _Y
            raise PredictionFileError(f"{path}: sample {sid!r}: {name}: missing value (null)")
        if len(x) != len(y):
            raise PredictionFileError(f"{path}: sample {sid!r}: x has {len(x)} steps, y {len(y)}")
        modes.append(np.stack([np.asarray(x, np.float64), np.asarray(y, np.float64)], -1))
        ps.append(np.nan if p is None else float(p))
    out: dict[str, SampleModes] = {}
    for sid, (modes, ps) in grouped.items():
        if len({m.shape for m in modes}) != 1:
            raise PredictionFileError(f"{path}: sample {sid!r}: modes of different lengths")
        out[sid] = SampleModes(np.stack(modes), np.asarray(ps, np.float64))
    return out
