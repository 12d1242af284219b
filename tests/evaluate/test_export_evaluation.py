"""Table II for a model from outside: evaluations of an attack export, joined by the report.

The outside model is ``scripts/constant_velocity_predictions.py``, run as its own process: it
reads the exported files and the original ones with plain pickle only (never ontrack's
readers), so the expected values come from the files and the requested variants, not from the
code under test.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ontrack.attack.export import export_attacked_scenes
from ontrack.cli import main
from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint, evaluate_predictions
from ontrack.formats.evaluation.reading import load_evaluation
from ontrack.formats.evaluation.summary import Summary
from ontrack.reporting import build_report

SCRIPT = Path(__file__).parents[2] / "scripts" / "constant_velocity_predictions.py"
SOURCE = "nuscenes-prediction-samples/nuscenes_1"
VARIANTS = (("smooth_turn", 6.0), ("double_turn", -4.0), ("ripple_road", 3.0))
LIMIT = 2


@pytest.fixture(scope="module")
def loop(sample_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Export, outside predictions on both, and their evaluations through the command line."""
    root = tmp_path_factory.mktemp("table2")
    source = sample_data / SOURCE
    export_attacked_scenes(source, root / "export", VARIANTS, limit=LIMIT, progress=False)
    for name, scenes in (("original", source), ("export", root / "export")):
        subprocess.run(
            [sys.executable, str(SCRIPT), str(scenes), "--out", str(root / f"{name}.parquet")],
            check=True,
            capture_output=True,
        )
        limit = ["--limit", str(LIMIT)] if name == "original" else []
        data = str(scenes)
        out = str(root / "evals" / name)
        assert main(["evaluate", "--predictions", str(root / f"{name}.parquet"), "--data", data,
                     "--out", out, *limit]) == 0  # fmt: skip
    return {"root": root, "source": source}


def _original_ids(source: Path) -> set[str]:
    """``scenario/track@current`` of the first files' targets, read with pickle alone."""
    ids = set()
    for path in sorted(source.glob("sd_*.pkl")):
        raw = pickle.loads(path.read_bytes())
        meta = raw["metadata"]
        current = raw["length"] - 61  # the nuScenes prediction samples: 6 s future at 10 Hz
        ids |= {f"{meta['scenario_id']}/{t}@{current}" for t in meta["tracks_to_predict"]}
    return ids


def test_export_rows_are_the_attacked_variants_of_the_original_samples(
    loop: dict[str, Path],
) -> None:
    evals = loop["root"] / "evals"
    rows = pq.read_table(evals / "export" / "per_sample.parquet").to_pydict()
    original = pq.read_table(evals / "original" / "per_sample.parquet").to_pydict()
    assert len(original["sample_id"]) == LIMIT
    assert set(original["sample_id"]) <= _original_ids(loop["source"])
    # Sample by sample, the variants in the order exported, as `evaluate --attack` orders them.
    expected = [(s, k, p) for s in original["sample_id"] for k, p in VARIANTS]
    got = list(zip(rows["sample_id"], rows["attack_kind"], rows["attack_power"], strict=True))
    assert got == expected
    assert rows["attack_speed_scale"] == [1.0] * len(expected)
    assert set(rows["scenario_id"]) == set(original["scenario_id"])
    summary = Summary.read(evals / "export" / "summary.json")
    assert summary.settings.attack == tuple(f"{k}:{p:g}" for k, p in VARIANTS)
    assert summary.settings.attack_protocol == "faithful"
    assert summary.counts.predictions_matched == len(expected)
    assert summary.attack is not None and summary.attack.variants == summary.settings.attack


def test_report_of_original_and_export_is_table_ii(loop: dict[str, Path]) -> None:
    evals = loop["root"] / "evals"
    out = loop["root"] / "table2.md"
    assert main(["report", str(evals / "original"), str(evals / "export"), "--out", str(out)]) == 0
    assert "Table II" in out.read_text()
    report = build_report([load_evaluation(evals / "original"), load_evaluation(evals / "export")])
    assert [r.name for r in report.rows] == ["original"]
    (row,) = report.attack_rows
    rows = pq.read_table(evals / "export" / "per_sample.parquet").to_pydict()
    per_sample: dict[str, list[float]] = {}
    for sid, off in zip(rows["sample_id"], rows["offroad"], strict=True):
        per_sample.setdefault(sid, []).append(off)
    assert row.attacked.estimate == pytest.approx(
        np.mean([np.mean(v) for v in per_sample.values()])
    )
    original = pq.read_table(evals / "original" / "per_sample.parquet").column("offroad")
    assert row.original.estimate == pytest.approx(float(np.mean(original.to_numpy())))
    assert report.attack_protocol == "faithful"


def test_unpaired_and_misplaced_exports_are_refused(
    loop: dict[str, Path], sample_data: Path
) -> None:
    root = loop["root"]
    evals = root / "evals"
    other = root / "evals" / "other-source"
    assert main(["evaluate", "--predictions", str(root / "original.parquet"), "--data",
                 str(sample_data / "nuscenes-prediction-samples/nuscenes_2"), "--out", str(other),
                 "--limit", "1"]) == 0  # fmt: skip
    export = load_evaluation(evals / "export")
    with pytest.raises(ValueError, match="not among the samples"):
        build_report([load_evaluation(other), export])
    with pytest.raises(ValueError, match="must follow"):
        build_report([export, load_evaluation(evals / "original")])


def test_checkpoint_and_its_prediction_files_give_the_same_table_ii(
    loop: dict[str, Path], checkpoint: Path
) -> None:
    """Checkpoint evaluations of the original and the export, and their predictions.parquet
    scored as files from elsewhere, give one Table II."""
    root, source = loop["root"], str(loop["source"])
    dirs = {}
    for name, data, limit in (("original", source, LIMIT), ("export", str(root / "export"), None)):
        dirs[f"ckpt-{name}"] = root / f"ckpt-{name}"
        opts = EvaluationOptions(limit=limit, progress=False)
        summary = evaluate_checkpoint(checkpoint, data, dirs[f"ckpt-{name}"], opts)
        assert summary is not None
        dirs[f"file-{name}"] = root / f"file-{name}"
        evaluate_predictions(
            dirs[f"ckpt-{name}"] / "predictions.parquet",
            data,
            dirs[f"file-{name}"],
            EvaluationOptions(
                limit=limit, sample_settings=summary.settings.sample_config, strict=True
            ),
        )
    by_checkpoint = build_report(
        [load_evaluation(dirs[k]) for k in ("ckpt-original", "ckpt-export")]
    )
    by_file = build_report([load_evaluation(dirs[k]) for k in ("file-original", "file-export")])
    (a,), (b,) = by_checkpoint.attack_rows, by_file.attack_rows
    for field in ("original", "attacked", "increase"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x.estimate, x.low, x.high) == pytest.approx((y.estimate, y.low, y.high), abs=1e-9)
    assert Summary.read(dirs["ckpt-export"] / "summary.json").settings.attack_protocol == (
        "faithful"
    )
