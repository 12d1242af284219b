"""Checkpoint evaluation: its predictions.parquet scores the same, and DDP writes the same rows."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint, evaluate_predictions
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    ATTACK_SPEED_SCALE_COLUMN,
    AV2_SUBMISSION_COLUMNS,
    COUNT_KEYS,
    KEY_COLUMNS,
    NO_ATTACK,
    NUM_MODES_COLUMN,
    PER_MODE_COLUMNS,
    SAMPLE_ID_COLUMN,
    SETTINGS_KEYS,
)
from ontrack.formats.evaluation.summary import Summary
from ontrack.metrics import METRICS

LIMIT = 9  # odd: the two DDP shards differ in size, and nothing may be padded


@pytest.fixture(scope="module")
def single(
    checkpoint: Path, sample_data: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path, Summary]:
    data = str(sample_data / "nuscenes-prediction-samples")
    out = tmp_path_factory.mktemp("eval") / "single"
    summary = evaluate_checkpoint(
        checkpoint, data, out, EvaluationOptions(batch_size=4, limit=LIMIT)
    )
    assert summary is not None
    return data, out, summary


def test_checkpoint_predictions_file_scores_the_same(
    single: tuple[str, Path, Summary], tmp_path: Path
) -> None:
    data, out, summary = single
    assert summary.counts.predictions_matched == LIMIT
    assert summary.settings.run_config is not None
    assert summary.settings.run_config["model"]["name"] == "autobots"
    predictions = pq.read_table(out / "predictions.parquet")
    assert predictions.column_names == [*AV2_SUBMISSION_COLUMNS, SAMPLE_ID_COLUMN]
    assert predictions.num_rows == 6 * LIMIT
    per_sample = pq.read_table(out / "per_sample.parquet")
    assert per_sample.column_names == [
        *KEY_COLUMNS,
        *ATTACK_COLUMNS,
        ATTACK_SPEED_SCALE_COLUMN,
        *METRICS,
        *PER_MODE_COLUMNS,
        NUM_MODES_COLUMN,
    ]
    assert {str(per_sample.schema.field(n).type) for n in METRICS} == {"double"}
    assert set(per_sample.column("attack_kind").to_pylist()) == {NO_ATTACK}
    assert set(per_sample.column("attack_power").to_pylist()) == {0.0}
    written = summary.to_dict()
    assert {"name", "metrics", "counts", "settings", "timing"} <= set(written)
    assert set(COUNT_KEYS) <= set(written["counts"])
    assert set(SETTINGS_KEYS) <= set(written["settings"])
    assert set(summary.metrics) == set(METRICS)

    again = evaluate_predictions(
        out / "predictions.parquet",
        data,
        tmp_path / "again",
        EvaluationOptions(limit=LIMIT, sample_settings=summary.settings.sample_config, strict=True),
    )
    for name, interval in summary.metrics.items():
        other = again.metrics[name]
        assert other.count == interval.count, name
        for field in ("estimate", "low", "high"):
            a, b = getattr(interval, field), getattr(other, field)
            both_nan = math.isnan(a) and math.isnan(b)
            assert both_nan or math.isclose(a, b, abs_tol=1e-6), (name, a, b)
    rescored = pq.read_table(tmp_path / "again" / "per_sample.parquet")
    for name in METRICS:
        np.testing.assert_allclose(
            rescored.column(name).to_numpy(), per_sample.column(name).to_numpy(), atol=1e-6
        )
    # The file's evaluation keeps the predictions it scored (``ontrack plot`` draws them):
    # the same rows, which scored again give the same table, bit for bit.
    kept = pq.read_table(tmp_path / "again" / "predictions.parquet")
    assert kept.column_names == predictions.column_names

    def rows(table: pa.Table) -> list[tuple[object, ...]]:
        return sorted(zip(*(table.column(c).to_pylist() for c in table.column_names), strict=True))

    assert rows(kept) == rows(predictions)
    evaluate_predictions(
        tmp_path / "again" / "predictions.parquet",
        data,
        tmp_path / "third",
        EvaluationOptions(limit=LIMIT, sample_settings=summary.settings.sample_config, strict=True),
    )
    third = (tmp_path / "third" / "per_sample.parquet").read_bytes()
    assert third == (tmp_path / "again" / "per_sample.parquet").read_bytes()


@pytest.mark.slow
def test_two_gloo_processes_write_the_same_rows_as_one(
    checkpoint: Path, single: tuple[str, Path, Summary], tmp_path: Path
) -> None:
    data, out, _ = single
    options = EvaluationOptions(batch_size=4, limit=LIMIT, devices=2, strategy="ddp_spawn")
    summary = evaluate_checkpoint(checkpoint, data, tmp_path / "ddp", options)
    assert summary is not None and summary.counts.rows == LIMIT
    assert not (tmp_path / "ddp" / ".ranks").exists()
    one = pq.read_table(out / "per_sample.parquet").sort_by("sample_id").to_pandas()
    two = pq.read_table(tmp_path / "ddp" / "per_sample.parquet").sort_by("sample_id").to_pandas()
    assert list(one.columns) == list(two.columns)
    assert one[list(KEY_COLUMNS)].equals(two[list(KEY_COLUMNS)])
    for name in METRICS:
        np.testing.assert_allclose(two[name], one[name], rtol=1e-5, atol=1e-6, err_msg=name)
    for name in PER_MODE_COLUMNS:
        np.testing.assert_allclose(
            np.stack(two[name]), np.stack(one[name]), rtol=1e-5, atol=1e-6, err_msg=name
        )


def test_checkpoint_evaluation_is_quiet(
    checkpoint: Path,
    sample_data: Path,
    tmp_path: Path,
    recwarn: pytest.WarningsRecorder,
    lightning_notices: list[str],
) -> None:
    """No device banners, adverts or torch's LeafSpec deprecation around the predict loop."""
    from ontrack.training.notices import KNOWN_NOTICES

    data = str(sample_data / "nuscenes-prediction-samples")
    evaluate_checkpoint(
        checkpoint, data, tmp_path / "quiet", EvaluationOptions(batch_size=4, limit=2)
    )
    assert not [n for n in lightning_notices if n.startswith(KNOWN_NOTICES)], lightning_notices
    assert not [w for w in recwarn if "LeafSpec" in str(w.message)]


# ------------------------------------------------- a checkpoint describes its own model


@pytest.fixture(scope="module")
def waymo_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The README's Waymo recipe (``data=waymo_samples``: 80-step futures), 2 steps."""
    from ontrack.cli import main

    run_dir = tmp_path_factory.mktemp("waymo") / "run"
    recipe = ["data=waymo_samples", "aux=offroad", "model=autobots_tiny", "trainer.max_steps=2"]
    quiet = ["trainer.enable_progress_bar=false", "trainer.num_threads=1", f"run_dir={run_dir}"]
    assert main(["train", *recipe, *quiet]) == 0
    return run_dir / "checkpoints" / "last.ckpt"


def _evaluate(*args: str) -> tuple[int, str]:
    import contextlib
    import io

    from ontrack.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["evaluate", *args, "--json"])
    return status, err.getvalue().strip()


def test_the_readme_waymo_recipe_is_scored_on_the_waymo_samples(
    waymo_checkpoint: Path, sample_data: Path, tmp_path: Path
) -> None:
    import json

    waymo = str(sample_data / "waymo-scenarionet")
    status, err = _evaluate(str(waymo_checkpoint), "--data", waymo, "--out", str(tmp_path / "e"))
    assert status == 0, err
    summary = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert summary["settings"]["prediction_steps"] == 80
    assert summary["settings"]["sample_config"]["future_steps"] == 80
    assert summary["counts"]["predictions_matched"] == summary["counts"]["samples"] == 16
    assert summary["metrics"]["min_ade"]["count"] == 16

    # --future-steps with a checkpoint must be the checkpoint's (it was silently ignored).
    status, err = _evaluate(
        str(waymo_checkpoint), "--data", waymo, "--out", str(tmp_path / "f"), "--future-steps", "60"
    )
    assert status == 2 and len(err.splitlines()) == 1
    assert "--future-steps 60:" in err and "trained with future_steps=80" in err
    assert not (tmp_path / "f").exists()


def test_a_cache_prepared_with_other_sample_settings_is_refused(
    waymo_checkpoint: Path, sample_data: Path, tmp_path: Path
) -> None:
    from ontrack.cli import main

    waymo = str(sample_data / "waymo-scenarionet")
    other, same = tmp_path / "other", tmp_path / "same"
    assert main(["data", "prepare", waymo, "--out", str(other), "--num-agents", "8",
                 "--future-steps", "80", "--json"]) == 0  # fmt: skip
    assert main(["data", "prepare", waymo, "--out", str(same), "--future-steps", "80",
                 "--json"]) == 0  # fmt: skip
    (other_cache,), (same_cache,) = list(other.iterdir()), list(same.iterdir())
    status, err = _evaluate(
        str(waymo_checkpoint), "--data", str(other_cache), "--out", str(tmp_path / "e")
    )
    assert status == 2 and len(err.splitlines()) == 1, err
    assert f"{other_cache}: the cache was prepared with other sample settings" in err
    assert "num_agents 16 != 8" in err and "future_steps" not in err
    status, err = _evaluate(
        str(waymo_checkpoint), "--data", str(same_cache), "--out", str(tmp_path / "s")
    )
    assert status == 0, err


def test_an_old_checkpoint_is_rebuilt_from_its_run_configuration(
    waymo_checkpoint: Path, tmp_path: Path
) -> None:
    """A checkpoint written before the description: the horizon from its data settings."""
    import torch

    from ontrack.training.checkpoint_model import DESCRIPTION_KEY, Checkpoint

    ckpt = torch.load(waymo_checkpoint, map_location="cpu", weights_only=False)
    described = ckpt["hyper_parameters"][DESCRIPTION_KEY]
    assert described["model"]["kwargs"]["future_steps"] == described["future_steps"] == 80
    assert described["sample"]["future_steps"] == 80 and described["num_modes"] == 6
    del ckpt["hyper_parameters"][DESCRIPTION_KEY]
    del ckpt["hyper_parameters"]["model"]["kwargs"]["future_steps"]  # as old runs saved it
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)
    loaded = Checkpoint.load(old)
    assert loaded.model.future_steps == 80 and loaded.description.legacy
    assert loaded.sample.future_steps == 80

    del ckpt["hyper_parameters"]["model"]
    torch.save(ckpt, old)
    with pytest.raises(ValueError, match="no checkpoint_model and no model configuration"):
        Checkpoint.load(old)


@pytest.mark.parametrize("damage", ["text", "random bytes", "truncated", "empty"])
def test_a_file_that_is_not_a_checkpoint_is_one_line(
    checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    from ontrack.cli import main

    bad = tmp_path / "model.ckpt"
    whole = checkpoint.read_bytes()
    bad.write_bytes(
        {
            "text": b"not a checkpoint\n",
            "random bytes": bytes(range(256)) * 4,
            "truncated": whole[: len(whole) // 2],
            "empty": b"",
        }[damage]
    )
    out = tmp_path / "eval"
    assert main(["evaluate", str(bad), "--data", "synthetic:4:1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert f"checkpoint {bad}: not a" in err and "Traceback" not in err
    assert not out.exists()  # the failed evaluation leaves nothing behind
