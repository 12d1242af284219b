"""Mutations of a valid prediction file: exit 0 with the right counts or exit 2 naming the field.

Each mutation of a valid Argoverse 2 submission (or of its nuScenes JSON) is scored by the real
command (``ontrack evaluate --predictions ... --json``, in-process): types, NaN/inf, lengths,
sizes, encodings, orders, duplicates, huge values and many modes. A case either ends with exit
0, the expected counts, and every sample it did not touch scored bit for bit as from the valid
file; or with exit 2 and one line naming the file and the field. An exception escaping the
command (a traceback for the user) fails the test. Peak memory of a key with 500 modes is
measured in a fresh process.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ontrack._limits import COORDINATE_RANGE
from ontrack.formats.evaluation.files import PER_SAMPLE_FILE
from ontrack.formats.predictions import MAX_MODES
from ontrack.metrics import METRICS
from tests.prediction_cases import evaluate, source_read_once, write
from tests.prediction_writers import constant_velocity, write_av2, write_nuscenes

LIMIT = 4  # samples scored (the first ones of the source), 6 rows each
BAD = 1  # the sample most mutations touch: rows 6-11
ROW = 7  # mode 1 of sample BAD
X, Y = "predicted_trajectory_x", "predicted_trajectory_y"

#: Peak resident memory of ``ontrack evaluate`` on a file with a 500-mode key (a fresh process:
#: torch, pyarrow and the samples included). Measured ~0.6 GB after the change; before it, the
#: batch was padded to 500 modes and the pairwise diversity term alone held 4 x 500^2 x 60 x 2
#: float64 (0.96 GB) several times over.
PEAK_MEMORY_BOUND_GB = 1.5


@dataclass
class Case:
    data: str
    export: pa.Table
    pred: np.ndarray
    table: pa.Table
    reference: dict[str, list[float]]  # sample_id -> metric values of the valid file
    root: Path
    names: Iterator[int] = field(default_factory=lambda: iter(range(10**6)))

    def path(self, suffix: str = ".parquet") -> Path:
        return self.root / f"m{next(self.names)}{suffix}"


@pytest.fixture(scope="module", autouse=True)
def _read_once() -> Iterator[None]:
    with source_read_once():
        yield


def _metrics(per_sample: pa.Table) -> dict[str, list[float]]:
    ids = per_sample.column("sample_id").to_pylist()
    values = [per_sample.column(n).to_pylist() for n in METRICS]
    return {sid: [v[i] for v in values] for i, sid in enumerate(ids)}


@pytest.fixture(scope="module")
def case(
    sample_data: Path, nuscenes_export: Path, tmp_path_factory: pytest.TempPathFactory
) -> Case:
    export = pq.read_table(nuscenes_export).slice(0, LIMIT)
    pred = constant_velocity(export)
    root = tmp_path_factory.mktemp("fuzz")
    good = write_av2(export, pred, root / "good.parquet")
    data = str(sample_data / "nuscenes-prediction-samples")
    code, summary, err = evaluate(good, data, root / "eval-good", LIMIT)
    assert code == 0 and summary is not None, err
    assert summary["counts"]["malformed"] == {}
    reference = _metrics(pq.read_table(root / "eval-good" / PER_SAMPLE_FILE))
    return Case(data, export, pred, pq.read_table(good), reference, root)


# --- mutations -----------------------------------------------------------------------------


def _set(table: pa.Table, name: str, row: int, value: object) -> pa.Table:
    values = table.column(name).to_pylist()
    values[row] = value
    i = table.column_names.index(name)
    return table.set_column(i, name, pa.array(values, type=table.schema.field(name).type))


def _replace(table: pa.Table, name: str, column: pa.Array) -> pa.Table:
    return table.set_column(table.column_names.index(name), name, column)


def _point(table: pa.Table, name: str, row: int, step: int, value: float) -> pa.Table:
    points = table.column(name)[row].as_py()
    points[step] = value
    return _set(table, name, row, points)


def _many_modes(case: Case, count: int) -> pa.Table:
    """Sample BAD with ``count`` distinct modes (lateral offsets of its first mode)."""
    rows = case.table.slice(BAD * 6, 1).to_pylist()[0]
    extra = []
    for k in range(count):
        row = dict(rows)
        row[Y] = [v + 0.01 * k for v in rows[Y]]
        row["probability"] = 1.0 / count
        extra.append(row)
    keep = [i for i in range(case.table.num_rows) if i // 6 != BAD]
    return pa.concat_tables(
        [case.table.take(keep), pa.Table.from_pylist(extra, schema=case.table.schema)]
    )


def _json(case: Case, edit: Callable[[list[dict[str, Any]]], object]) -> Path:
    path = write_nuscenes(case.export, case.pred, case.path(".json"))
    entries = json.loads(path.read_text())
    result = edit(entries)
    if isinstance(result, bytes):
        path.write_bytes(result)
    else:
        path.write_text(json.dumps(entries if result is None else result))
    return path


def _json_set(entries: list[dict[str, Any]], field_name: str, value: object) -> None:
    entries[BAD][field_name] = value


def _json_del(entries: list[dict[str, Any]], field_name: str) -> None:
    del entries[BAD][field_name]


@dataclass(frozen=True)
class Ok:
    """Exit 0: these counts, and every sample but ``touched`` scored as from the valid file."""

    counts: dict[str, Any]
    touched: frozenset[int] = frozenset()
    scored: int = LIMIT
    #: A batch that mixes mode counts is scored through the kernels' masked path (padded
    #: modes), whose sums round differently in the last bit (~1e-16) from the unmasked path
    #: a batch of 6-mode samples takes: the untouched samples are then compared to 1e-12.
    padded: bool = False


@dataclass(frozen=True)
class Refused:
    """Exit 2: one line naming the file and each fragment (the field, what was expected)."""

    fragments: tuple[str, ...]


def _left_out(reason: str) -> Ok:
    """Sample BAD's key counted under ``reason`` and left out; the other samples scored."""
    return Ok(
        {"malformed": {reason: 1}, "samples_without_prediction": {"no prediction in the file": 1}},
        frozenset({BAD}),
        LIMIT - 1,
    )


Make = Callable[[Case], Path]


def _parquet(mutate: Callable[[Case], pa.Table]) -> Make:
    return lambda case: write(mutate(case), case.path())


def _bytes(make: Callable[[Case], bytes], suffix: str = ".parquet") -> Make:
    def build(case: Case) -> Path:
        path = case.path(suffix)
        path.write_bytes(make(case))
        return path

    return build


def _good_bytes(case: Case) -> bytes:
    return (case.root / "good.parquet").read_bytes()


MUTATIONS: list[tuple[str, Make, Ok | Refused]] = [
    # types: one line naming the column, before any sample is read
    ("bool probability", _parquet(lambda c: _replace(c.table, "probability",
        pa.array([True] * c.table.num_rows))), Refused(("column 'probability'", "got bool"))),
    ("string probability", _parquet(lambda c: _replace(c.table, "probability",
        pa.array([str(v) for v in c.table.column("probability").to_pylist()]))),
        Refused(("column 'probability'", "got string"))),
    ("string trajectory", _parquet(lambda c: _replace(c.table, X,
        pa.array([["x"] * 60] * c.table.num_rows))), Refused((f"column '{X}'", "list<"))),
    ("scalar trajectory", _parquet(lambda c: _replace(c.table, Y,
        pa.array([1.0] * c.table.num_rows))), Refused((f"column '{Y}'", "got double"))),
    ("bool trajectory", _parquet(lambda c: _replace(c.table, X,
        pa.array([[True] * 60] * c.table.num_rows))), Refused((f"column '{X}'", "bool"))),
    ("float scenario_id", _parquet(lambda c: _replace(c.table, "scenario_id",
        pa.array([1.5] * c.table.num_rows))), Refused(("column 'scenario_id'", "double"))),
    ("bool sample_id", _parquet(lambda c: _replace(c.table, "sample_id",
        pa.array([False] * c.table.num_rows))), Refused(("column 'sample_id'", "bool"))),
    ("missing column", _parquet(lambda c: c.table.drop_columns([Y])),
        Refused((f"missing columns ['{Y}']",))),
    # accepted types: the same scores
    ("large_list trajectories", _parquet(lambda c: _replace(c.table, X,
        c.table.column(X).cast(pa.large_list(pa.float64())))), Ok({"malformed": {}})),
    ("fixed_size_list trajectories", _parquet(lambda c: _replace(c.table, Y,
        c.table.column(Y).cast(pa.list_(pa.float64(), 60)))), Ok({"malformed": {}})),
    ("dictionary-encoded keys", _parquet(lambda c: _replace(c.table, "sample_id",
        c.table.column("sample_id").dictionary_encode())), Ok({"malformed": {}})),
    ("extra column", _parquet(lambda c: c.table.append_column("note",
        pa.array(["x"] * c.table.num_rows))), Ok({"malformed": {}})),
    # sizes and encodings of the file itself
    ("zero rows", _parquet(lambda c: c.table.slice(0, 0)), Refused(("no predictions in",))),
    ("empty file", _bytes(lambda c: b""), Refused(("cannot read as Parquet",))),
    ("truncated file", _bytes(lambda c: _good_bytes(c)[: len(_good_bytes(c)) // 2]),
        Refused(("cannot read as Parquet",))),
    ("JSON text named .parquet", _bytes(lambda c: b"[]"), Refused(("cannot read as Parquet",))),
    ("every trajectory 59 points", _parquet(lambda c: _replace(_replace(c.table, X, pa.array(
        [v[:59] for v in c.table.column(X).to_pylist()])), Y, pa.array(
        [v[:59] for v in c.table.column(Y).to_pylist()]))),
        Refused(("wrong trajectory length", "no trajectory has 60 points"))),
    ("every x 59 points", _parquet(lambda c: _replace(c.table, X, pa.array(
        [v[:59] for v in c.table.column(X).to_pylist()]))), Ok({
        "malformed": {"wrong trajectory length": LIMIT},
        "samples_without_prediction": {"no prediction in the file": LIMIT}},
        frozenset(range(LIMIT)), 0)),
    # values of one row: its key is left out and counted
    ("NaN point", _parquet(lambda c: _point(c.table, Y, ROW, 30, math.nan)),
        _left_out("non-finite trajectory")),
    ("inf probability", _parquet(lambda c: _set(c.table, "probability", ROW, math.inf)),
        _left_out("non-finite probability")),
    ("negative probability", _parquet(lambda c: _set(c.table, "probability", ROW, -0.1)),
        _left_out("negative probability")),
    ("null probability", _parquet(lambda c: _set(c.table, "probability", ROW, None)),
        _left_out("missing value")),
    ("null trajectory", _parquet(lambda c: _set(c.table, X, ROW, None)),
        _left_out("missing value")),
    ("null point", _parquet(lambda c: _point(c.table, X, ROW, 3, None)),  # type: ignore[arg-type]
        _left_out("missing value")),
    ("59 points in one row", _parquet(lambda c: _set(c.table, X, ROW,
        c.table.column(X)[ROW].as_py()[:59])), _left_out("wrong trajectory length")),
    ("61 points in one row", _parquet(lambda c: _set(c.table, Y, ROW,
        [*c.table.column(Y)[ROW].as_py(), 0.0])), _left_out("wrong trajectory length")),
    ("all probabilities 0", _parquet(lambda c: _replace(c.table, "probability", pa.array(
        [0.0 if i // 6 == BAD else p for i, p in enumerate(c.table.column("probability")
         .to_pylist())]))), _left_out("probabilities sum to 0")),
    # huge values
    ("coordinate 1e17", _parquet(lambda c: _point(c.table, X, ROW, 10, 1e17)),
        _left_out("coordinate out of range")),
    ("coordinate 1e155", _parquet(lambda c: _point(c.table, Y, ROW, 59, -1e155)),
        _left_out("coordinate out of range")),
    ("coordinate 1.5 x range from the origin", _parquet(lambda c: _point(c.table, X, ROW, 0,
        c.export.column("origin_x")[BAD].as_py() + 1.5 * COORDINATE_RANGE)),
        _left_out("coordinate out of range")),
    ("coordinate within the range", _parquet(lambda c: _point(c.table, X, ROW, 0,
        c.export.column("origin_x")[BAD].as_py() + 0.5 * COORDINATE_RANGE)),
        Ok({"malformed": {}}, frozenset({BAD}))),
    ("probabilities 1e308", _parquet(lambda c: _replace(c.table, "probability", pa.array(
        [1e308] * c.table.num_rows))), Ok({"malformed": {}, "normalised_probabilities": LIMIT},
        frozenset(range(LIMIT)))),
    # orders and duplicates
    ("mode-major order", _parquet(lambda c: c.table.take(
        np.arange(c.table.num_rows).reshape(-1, 6).T.ravel())), Ok({"malformed": {}})),
    ("copies of five rows", _parquet(lambda c: pa.concat_tables(
        [c.table, c.table.take([0, 7, 7, 13, 23])])), Ok({"malformed": {"duplicate row": 5}})),
    ("unknown sample_id", _parquet(lambda c: pa.concat_tables([c.table, _replace(
        c.table.slice(0, 6), "sample_id", pa.array(["nowhere"] * 6))])),
        Ok({"predictions_without_sample": {"sample_id not in the data": 1}})),
    ("null key", _parquet(lambda c: _set(c.table.drop_columns(["sample_id"]), "track_id", ROW,
        None)), Ok({"malformed": {"missing key": 1}, "normalised_probabilities": 1},
        frozenset({BAD}))),
    # many modes
    (f"{MAX_MODES} modes", _parquet(lambda c: _many_modes(c, MAX_MODES)),
        Ok({"malformed": {}, "mode_counts": {str(MAX_MODES): 1, "6": LIMIT - 1}},
        frozenset({BAD}), padded=True)),
    ("500 modes", _parquet(lambda c: _many_modes(c, 500)), _left_out("too many modes")),
    # nuScenes JSON
    ("JSON", lambda c: _json(c, lambda e: None), Ok({"malformed": {}})),
    ("JSON in UTF-16", lambda c: _json(c, lambda e: json.dumps(e).encode("utf-16")),
        Ok({"malformed": {}})),
    ("JSON with a BOM", lambda c: _json(c, lambda e: b"\xef\xbb\xbf" + json.dumps(e).encode()),
        Ok({"malformed": {}})),
    ("JSON in Latin-1", lambda c: _json(c, lambda e: json.dumps(
        [{**e[0], "instance": "caf\xe9"}], ensure_ascii=False).encode("latin-1")),
        Refused(("cannot read as JSON", "utf-8"))),
    ("JSON boolean probability", lambda c: _json(c, lambda e: _json_set(
        e, "probabilities", [True, *e[BAD]["probabilities"][1:]])), _left_out("wrong type")),
    ("JSON string coordinate", lambda c: _json(c, lambda e: _json_set(
        e, "prediction", [[["0.5", 0.0]] * 60] * 6)), _left_out("wrong type")),
    ("JSON ragged prediction", lambda c: _json(c, lambda e: _json_set(
        e, "prediction", [[[0.0, 0.0]] * 60] * 5 + [[[0.0]] * 60])),
        _left_out("wrong trajectory shape")),
    ("JSON NaN", lambda c: _json(c, lambda e: _json_set(
        e, "prediction", [[[math.nan, 0.0]] * 60] * 6)), _left_out("non-finite trajectory")),
    ("JSON copy of an entry", lambda c: _json(c, lambda e: [*e, e[2]]),
        Ok({"malformed": {"duplicate entry": 1}})),
    ("JSON nested 100000 deep", _bytes(lambda c: b"[" * 100_000 + b"]" * 100_000, ".json"),
        Refused(("cannot read as JSON", "nested more deeply"))),
    ("JSON object", _bytes(lambda c: b'{"a": 1}', ".json"), Refused(("expected a JSON list",))),
    ("JSON empty list", _bytes(lambda c: b"[]", ".json"), Refused(("no predictions in",))),
    ("JSON entry without prediction", lambda c: _json(c, lambda e: _json_del(e, "prediction")),
        Refused((f"entry {BAD}: missing fields ['prediction']",))),
]  # fmt: skip


def test_there_are_at_least_thirty_mutations() -> None:
    assert len(MUTATIONS) >= 30
    assert len({name for name, _, _ in MUTATIONS}) == len(MUTATIONS)


@pytest.mark.parametrize(("name", "make", "outcome"), MUTATIONS, ids=[m[0] for m in MUTATIONS])
def test_mutation_is_counted_or_refused_naming_file_and_field(
    case: Case, name: str, make: Make, outcome: Ok | Refused
) -> None:
    path = make(case)
    out = case.root / f"eval-{path.stem}"
    code, summary, err = evaluate(path, case.data, out, LIMIT)
    assert "Traceback" not in err
    if isinstance(outcome, Refused):
        assert code == 2, (name, summary)
        assert err.count("\n") == 1, err  # one line
        assert str(path) in err, err
        for fragment in outcome.fragments:
            assert fragment in err, (fragment, err)
        assert not out.exists() or not any(out.iterdir())
        return
    assert code == 0, err
    assert summary is not None
    counts = summary["counts"]
    for key, expected in outcome.counts.items():
        assert counts[key] == expected, (key, counts)
    assert counts["predictions_matched"] == outcome.scored
    scored = _metrics(pq.read_table(out / PER_SAMPLE_FILE))
    ids = case.export.column("sample_id").to_pylist()
    for i, sid in enumerate(ids):
        if i in outcome.touched:
            continue
        assert sid in scored, (name, sid)
        # bit for bit: NaN (a metric not defined for the sample) compared as NaN
        a, b = np.asarray(scored[sid]), np.asarray(case.reference[sid])
        if outcome.padded:
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"{name} {sid}")
        else:
            assert a.tobytes() == b.tobytes(), (name, sid, a - b)


def test_strict_makes_a_counted_problem_an_error_naming_the_field(case: Case) -> None:
    path = write(_point(case.table, Y, ROW, 30, math.nan), case.path())
    code, _, err = evaluate(path, case.data, case.root / "eval-strict", LIMIT, "--strict")
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert str(path) in err and "predicted_trajectory_x/y: NaN or inf" in err
    assert "row 7" in err and err.rstrip().endswith("(--strict)")


#: The child reports its own peak, VmHWM: ``ru_maxrss`` also counts the peak of the process
#: it was started from (the test runner) when the start was a vfork and exec.
_PEAK = """
import resource, sys
from ontrack.cli import main
code = main(sys.argv[1:])
try:
    with open("/proc/self/status") as status:
        peak = next(int(line.split()[1]) for line in status if line.startswith("VmHWM:"))
except OSError:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(code, peak)
"""


@pytest.mark.parametrize("modes", [500])
def test_peak_memory_of_many_modes_is_bounded(case: Case, modes: int) -> None:
    path = write(_many_modes(case, modes), case.path())
    out = case.root / f"eval-peak-{modes}"
    result = subprocess.run(
        [sys.executable, "-c", _PEAK, "evaluate", "--predictions", str(path), "--data",
         case.data, "--out", str(out), "--limit", str(LIMIT), "--json"],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip
    code, peak_kb = result.stdout.split()[-2:]
    assert code == "0", result.stderr
    peak_gb = int(peak_kb) / 2**20
    print(f"peak RSS with a {modes}-mode key: {peak_gb:.2f} GB")
    assert peak_gb < PEAK_MEMORY_BOUND_GB
