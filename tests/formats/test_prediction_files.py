"""A prediction file scores the same whatever the order of its rows; copies are never modes.

The Argoverse 2 submission format does not order its rows (nor does the nuScenes JSON order its
entries): a key's modes may be anywhere in the file. Every permutation of a valid file's rows
must give a bit-identical ``per_sample.parquet`` and the same summary, and exact copies of rows
must change no score and be counted one by one. Real nuScenes samples, constant-velocity
predictions written from the exported Parquet (as an outside user would).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ontrack.formats.evaluation.files import PER_SAMPLE_FILE
from tests.prediction_cases import evaluate, float_bits, source_read_once, write
from tests.prediction_writers import MODES, constant_velocity, write_av2, write_nuscenes

LIMIT = 8  # samples (the first ones of the source)
M = len(MODES)


@pytest.fixture(scope="module", autouse=True)
def _read_once() -> Iterator[None]:
    with source_read_once():
        yield


@pytest.fixture(scope="module")
def case(
    sample_data: Path, nuscenes_export: Path, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Any]:
    """The source, a valid file (6 rows per sample, sample-major) and its results."""
    export = pq.read_table(nuscenes_export).slice(0, LIMIT)
    pred = constant_velocity(export)
    root = tmp_path_factory.mktemp("orders")
    good = write_av2(export, pred, root / "good.parquet")
    data = str(sample_data / "nuscenes-prediction-samples")
    code, summary, err = evaluate(good, data, root / "eval-good", LIMIT)
    assert code == 0, err
    assert summary is not None and summary["counts"]["malformed"] == {}
    assert summary["counts"]["predictions_matched"] == LIMIT
    return {
        "data": data,
        "export": export,
        "pred": pred,
        "table": pq.read_table(good),
        "summary": summary,
        "per_sample": (root / "eval-good" / PER_SAMPLE_FILE).read_bytes(),
        "bits": float_bits(pq.read_table(root / "eval-good" / PER_SAMPLE_FILE)),
        "root": root,
    }


def _score(case: dict[str, Any], table: pa.Table, name: str) -> tuple[dict[str, Any], Path]:
    path = write(table, case["root"] / f"{name}.parquet")
    out = case["root"] / f"eval-{name}"
    code, summary, err = evaluate(path, case["data"], out, LIMIT)
    assert code == 0, err
    assert summary is not None
    return summary, out / PER_SAMPLE_FILE


def _same_results(case: dict[str, Any], summary: dict[str, Any], per_sample: Path) -> None:
    """Bit-identical per_sample.parquet, the same metrics (intervals included)."""
    assert float_bits(pq.read_table(per_sample)) == case["bits"]
    assert per_sample.read_bytes() == case["per_sample"]
    assert json.dumps(summary["metrics"], sort_keys=True) == json.dumps(
        case["summary"]["metrics"], sort_keys=True
    )


def _counts_without(summary: dict[str, Any], *names: str) -> dict[str, Any]:
    return {k: v for k, v in summary["counts"].items() if k not in names}


_names = iter(range(10**6))


@pytest.mark.parametrize(
    "order",
    ["mode-major", "reversed", "modes-reversed", "interleaved-halves"],
)
def test_every_row_order_scores_the_same(case: dict[str, Any], order: str) -> None:
    n = case["table"].num_rows
    rows = np.arange(n)
    permutation = {
        # all first modes, then all second modes, ...: no key's rows are adjacent
        "mode-major": rows.reshape(-1, M).T.ravel(),
        "reversed": rows[::-1],
        # the samples in order, each one's modes reversed: mode order differs from the file's
        "modes-reversed": rows.reshape(-1, M)[:, ::-1].ravel(),
        "interleaved-halves": np.stack([rows[: n // 2], rows[n // 2 :]], 1).ravel(),
    }[order]
    assert sorted(permutation.tolist()) == rows.tolist()
    summary, per_sample = _score(case, case["table"].take(permutation), order)
    _same_results(case, summary, per_sample)
    assert summary["counts"] == case["summary"]["counts"]


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_random_orders_and_copies_score_the_same_and_count_each_copy(
    case: dict[str, Any], data: st.DataObject
) -> None:
    table: pa.Table = case["table"]
    n = table.num_rows
    copies = data.draw(st.lists(st.integers(0, n - 1), max_size=2 * M), label="copies")
    order = data.draw(st.permutations(range(n + len(copies))), label="order")
    rows = np.concatenate([np.arange(n), np.asarray(copies, dtype=np.int64)])[np.asarray(order)]
    summary, per_sample = _score(case, table.take(rows), f"random-{next(_names)}")
    _same_results(case, summary, per_sample)
    counts = summary["counts"]
    assert counts["malformed"] == ({"duplicate row": len(copies)} if copies else {})
    assert counts["prediction_rows"] == n + len(copies)
    assert counts["predictions"] == LIMIT  # keys, not rows
    assert _counts_without(summary, "malformed", "prediction_rows") == _counts_without(
        case["summary"], "malformed", "prediction_rows"
    )
    assert len(summary["problems"]) == min(len(copies), 20)
    assert all("duplicate of row" in m for m in summary["problems"])


def test_adjacent_copies_are_not_extra_modes(case: dict[str, Any]) -> None:
    """Every row twice, each copy next to its row: still 6 modes per sample."""
    table: pa.Table = case["table"]
    summary, per_sample = _score(case, table.take(np.repeat(np.arange(table.num_rows), 2)), "x2")
    _same_results(case, summary, per_sample)
    assert summary["counts"]["malformed"] == {"duplicate row": table.num_rows}
    assert summary["counts"]["mode_counts"] == {str(M): LIMIT}


def test_strict_refuses_a_copy(case: dict[str, Any]) -> None:
    table: pa.Table = case["table"]
    path = write(pa.concat_tables([table.slice(3, 1), table]), case["root"] / "strict.parquet")
    code, _, err = evaluate(path, case["data"], case["root"] / "eval-strict", LIMIT, "--strict")
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{path}: row 4 " in err and "duplicate of row 0" in err and "(--strict)" in err


def test_json_entry_and_mode_orders_score_the_same(case: dict[str, Any]) -> None:
    """nuScenes JSON: entries in any order, an entry's modes in any order (with their
    probabilities), and an exact copy of an entry: the results of the Parquet file."""
    export, pred = case["export"], case["pred"]
    root: Path = case["root"]
    entries = json.loads(write_nuscenes(export, pred, root / "a.json").read_text())
    rng = np.random.default_rng(0)
    shuffled = []
    for i in rng.permutation(len(entries)):
        entry = dict(entries[int(i)])
        modes = rng.permutation(M)
        entry["prediction"] = [entry["prediction"][m] for m in modes]
        entry["probabilities"] = [entry["probabilities"][m] for m in modes]
        shuffled.append(entry)
    shuffled.append(dict(shuffled[2]))
    path = root / "shuffled.json"
    path.write_text(json.dumps(shuffled))
    code, summary, err = evaluate(path, case["data"], root / "eval-json", LIMIT)
    assert code == 0, err
    assert summary is not None
    _same_results(case, summary, root / "eval-json" / PER_SAMPLE_FILE)
    assert summary["counts"]["malformed"] == {"duplicate entry": 1}


def test_log_windows_without_sample_id_say_it_is_needed(sample_data: Path, tmp_path: Path) -> None:
    """Argoverse 2 sensor logs: several windows per (scenario_id, track_id). Without a
    sample_id column every such key is refused with a message saying the column is needed;
    the keys of a single window are scored; with the column every window is scored."""
    from ontrack.data.export import export_samples

    limit = 25  # 21 tracks at the first window, 4 of them again at the second
    log = sample_data / "argoverse2" / "logs" / "3bffdcff-c3a7-38b6-a0f2-64196d130958"
    export_samples(log, tmp_path / "log.parquet", limit=limit)
    export = pq.read_table(tmp_path / "log.parquet")
    pred = constant_velocity(export)
    scenarios, tracks = (
        export.column("scenario_id").to_pylist(),
        export.column("track_id").to_pylist(),
    )
    keys = list(zip(scenarios, tracks, strict=True))
    windows = {k: keys.count(k) for k in keys}
    shared = [k for k, c in windows.items() if c > 1]
    assert shared, "the log should have tracks with several windows"
    path = write_av2(export, pred, tmp_path / "no-id.parquet", sample_id=False)
    code, summary, err = evaluate(path, str(log), tmp_path / "e1", limit)
    assert code == 0, err
    assert summary is not None
    counts = summary["counts"]
    assert counts["malformed"] == {}
    assert counts["predictions_without_sample"] == {"ambiguous key": len(shared)}
    assert counts["predictions_matched"] == sum(c == 1 for c in windows.values())
    ambiguous = [m for m in summary["problems"] if "samples (windows of a log)" in m]
    assert ambiguous and all("add a 'sample_id' column" in m for m in ambiguous)
    with_id = write_av2(export, pred, tmp_path / "id.parquet")
    code, summary, err = evaluate(with_id, str(log), tmp_path / "e2", limit, "--strict")
    assert code == 0, err
    assert summary is not None and summary["counts"]["predictions_matched"] == limit
