"""Two commands started together on one output: one claims it, the other fails cleanly.

Real processes (``python -m ontrack.cli``), released by a shared start time so that both reach
their claim at once. Never two successes on the same path; every surviving file complete.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ontrack.data.cache.read_cache import READ_CACHE_ENV
from tests.evaluation_files import write_evaluation
from tests.prediction_writers import constant_velocity, write_nuscenes

_AT = """
import sys, time
time.sleep(max(0.0, float(sys.argv[1]) - time.time()))
from ontrack.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _together(*argvs: list[str], delay: float = 4.0) -> list[tuple[int, str]]:
    """Run each argv of ``ontrack`` in its own process, all released at the same moment."""
    start = time.time() + delay
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _AT, str(start), *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for argv in argvs
    ]
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=600)
        out.append((p.returncode, stdout + stderr))
    return out


def _one_winner(results: list[tuple[int, str]], path: Path) -> None:
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    loser = next(text for code, text in results if code == 2)
    assert str(path) in loser and "Traceback" not in loser, loser
    assert "being written" in loser or "already exists" in loser, loser


@pytest.mark.slow
def test_two_evaluations_into_one_directory(
    sample_data: Path, nuscenes_export: Path, tmp_path: Path
) -> None:
    export = pq.read_table(nuscenes_export)
    preds = write_nuscenes(export, constant_velocity(export), tmp_path / "preds.json")
    out = tmp_path / "eval"
    argv = [
        "evaluate",
        "--predictions",
        str(preds),
        "--data",
        str(sample_data / "nuscenes-prediction-samples"),
        "--out",
        str(out),
        "--json",
    ]
    _one_winner(_together(argv, argv), out)
    assert sorted(p.name for p in out.iterdir()) == [
        "per_sample.parquet",
        "predictions.parquet",
        "summary.json",
    ]
    summary = json.loads((out / "summary.json").read_text())
    table = pq.read_table(out / "per_sample.parquet")
    assert table.num_rows == summary["counts"]["rows"] == export.num_rows


def test_two_reports_into_one_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    ids = [f"s{i}" for i in range(20)]
    a = write_evaluation(tmp_path / "a", ids, {"min_ade": rng.random(20)})
    b = write_evaluation(tmp_path / "b", ids, {"min_ade": rng.random(20)})
    out = tmp_path / "report.md"
    results = _together(
        ["report", str(a), str(b), "--out", str(out)],
        ["report", str(b), str(a), "--out", str(out)],
    )
    _one_winner(results, out)
    winner = next(text for code, text in results if code == 0)
    assert f"report written to {out}" in winner
    text = out.read_text()
    assert "min_ade" in text.lower() or "minade" in text.lower()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "report.md"]


def test_two_prepares_of_one_cache(tmp_path: Path) -> None:
    out = tmp_path / "cache"
    argv = ["data", "prepare", "synthetic:64:5", "--out", str(out), "--units-per-shard", "4"]
    results = _together(argv, argv)
    codes = sorted(code for code, _ in results)
    # The loser is refused while the winner works; a late starter finds the cache complete.
    assert codes in ([0, 2], [0, 0]), results
    if codes == [0, 2]:
        loser = next(text for code, text in results if code == 2)
        assert "being written" in loser and "Traceback" not in loser, loser
    (cache,) = [p for p in out.iterdir() if p.is_dir()]
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["num_samples"] > 0
    assert not list(cache.glob(".*lock")) and not list(cache.glob(".*tmp-*"))
    from ontrack.data.cache import SampleDataset

    assert len(SampleDataset(cache)) == manifest["num_samples"]


def test_killed_evaluation_is_refused_by_report(tmp_path: Path) -> None:
    from ontrack.io import LOCK_FILE

    ids = [f"s{i}" for i in range(5)]
    partial = write_evaluation(tmp_path / "partial", ids, {"min_ade": np.ones(5)})
    (partial / LOCK_FILE).write_text("pid 1 on host since then (ontrack evaluate)\n")
    done = subprocess.run(
        [sys.executable, "-m", "ontrack.cli", "report", str(partial)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done
    assert "incomplete" in done.stderr and str(partial) in done.stderr


@pytest.mark.slow
def test_ctrl_c_during_an_evaluation_leaves_nothing(
    sample_data: Path, nuscenes_export: Path, tmp_path: Path
) -> None:
    import signal

    from ontrack.io import LOCK_FILE

    export = pq.read_table(nuscenes_export)
    preds = write_nuscenes(export, constant_velocity(export), tmp_path / "preds.json")
    out = tmp_path / "eval"
    argv = ["evaluate", "--predictions", str(preds), "--data", str(sample_data), "--out", str(out)]
    # A read cache of its own: the command reads the whole tree (and writes its entry) when
    # interrupted, whatever earlier tests left in the session's read cache.
    read_cache = tmp_path / "read"
    env = {**os.environ, READ_CACHE_ENV: str(read_cache)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "ontrack.cli", *argv], stderr=subprocess.PIPE, text=True, env=env
    )
    deadline = time.time() + 120
    while not (out / LOCK_FILE).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert (out / LOCK_FILE).exists(), "the evaluation never claimed its output"
    time.sleep(1.0)  # reading the source (tens of seconds for the whole sample tree)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert not out.exists()
    # nor a half-written read-cache entry, its staging directory or its lock
    assert not read_cache.exists() or list(read_cache.iterdir()) == [], err
