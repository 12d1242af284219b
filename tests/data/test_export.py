"""``ontrack data export``: one row per sample, world frame, same selection as data prepare."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ontrack.cli import main
from ontrack.data.samples import to_agent
from ontrack.data.sources import load_samples
from ontrack.formats.export import EXPORT_COLUMNS, METADATA_KEY, export_schema


def test_export_round_trips_to_the_samples(sample_data: Path, nuscenes_export: Path) -> None:
    loaded = load_samples(sample_data / "nuscenes-prediction-samples")
    table = pq.read_table(nuscenes_export)
    assert table.column_names == list(EXPORT_COLUMNS)
    assert table.schema.remove_metadata() == export_schema()
    assert table.column("sample_id").to_pylist() == [s.sample_id for s in loaded.samples]
    meta = json.loads(table.schema.metadata[METADATA_KEY])
    assert meta["samples"] == len(loaded.samples) and meta["skipped"] == dict(loaded.skipped)
    rows = table.to_pylist()
    for s, row in zip(loaded.samples, rows, strict=True):
        assert (row["scenario_id"], row["track_id"], row["dataset"]) == (
            s.scenario_id, s.track_id, "nuscenes",
        )  # fmt: skip
        assert row["timestamp"] == pytest.approx(s.timestamp)
        origin = np.array([row["origin_x"], row["origin_y"]])
        np.testing.assert_array_equal(origin, s.origin)
        future = np.stack([row["future_x"], row["future_y"]], -1)
        np.testing.assert_allclose(
            to_agent(future, origin, np.asarray(row["yaw"])), s.future, atol=1e-9
        )
        valid = np.asarray(row["history_valid"])
        np.testing.assert_array_equal(valid, s.agent_valid[0])
        history = np.stack([row["history_x"], row["history_y"]], -1)
        assert np.isnan(history[~valid]).all()
        np.testing.assert_allclose(history[-1], s.origin, atol=1e-6)  # current step = origin


def test_export_command_counts_and_never_overwrites(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "synthetic.parquet"
    assert main(["data", "export", "synthetic:3:0", "--out", str(out)]) == 0
    assert "samples ->" in capsys.readouterr().out
    assert pq.read_table(out).num_rows == 3
    before = out.read_bytes()
    assert main(["data", "export", "synthetic:4:0", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_bytes() == before
