"""``ontrack evaluate CKPT --split``: one side of the run's own training split, counted."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from ontrack.cli import main
from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint
from ontrack.training.datamodule import SampleDataModule

SCENES = 12


def _unit_hash(key: str, seed: int) -> float:
    """The split hash, written out independently of the module (blake2b, 8 bytes)."""
    digest = hashlib.blake2b(f"{seed}\x00{key}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


@pytest.fixture(scope="module")
def three_way(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-step tiny run on 12 synthetic scenes with a validation and a test side."""
    from ontrack.training.run import prepare_run, train

    run_dir = tmp_path_factory.mktemp("three-way")
    settings, cfg = prepare_run(
        [
            "model=autobots_tiny",
            f"data.synthetic_scenes={SCENES}",
            "data.batch_size=4",
            "data.val_fraction=0.25",
            "data.test_fraction=0.25",
            "data.split_seed=1",
            "trainer.max_steps=2",
            "trainer.enable_progress_bar=false",
            "trainer.num_threads=1",
            f"run_dir={run_dir}",
        ]
    )
    result = train(settings, cfg, print_summary=False)
    assert result.metrics
    return settings.last_checkpoint


def test_split_test_scores_exactly_the_held_out_recordings(three_way: Path, tmp_path: Path) -> None:
    source = f"synthetic:{SCENES}:0"
    summary = evaluate_checkpoint(
        three_way, source, tmp_path / "test", EvaluationOptions(split="test")
    )
    assert summary is not None
    per_sample = pq.read_table(tmp_path / "test" / "per_sample.parquet")
    scored = set(per_sample.column("sample_id").to_pylist())
    dm = SampleDataModule(source, val_fraction=0.25, test_fraction=0.25, split_seed=1)
    dm.setup()
    assert dm.test_set is not None and dm.split is not None
    assert scored == {s.sample_id for s in dm.test_set}  # type: ignore[attr-defined]
    # the held-out recordings are those of the hash's top quarter (no fallback was needed)
    assert not dm.split.moved
    keys = {str(s.extras["split_key"]) for s in dm.test_set}  # type: ignore[attr-defined]
    everything = dm.train_keys | dm.val_keys | dm.test_keys
    assert keys == {k for k in everything if _unit_hash(k, 1) >= 0.75}
    counts = summary.counts
    assert counts.samples == len(scored) == counts.predictions_matched
    assert counts.not_in_split == {"train": len(dm.split.train), "val": len(dm.split.val)}
    split = summary.settings.split
    assert split.side == "test" and split.detail is not None
    assert split.detail.test_fraction == 0.25 and split.detail.note is None
    everything_summary = evaluate_checkpoint(three_way, source, tmp_path / "all")
    assert everything_summary is not None
    total = everything_summary.counts.samples
    assert counts.samples + sum(counts.not_in_split.values()) == total
    assert everything_summary.counts.not_in_split == {}


def test_split_test_of_a_run_without_one_is_a_clear_error(
    checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "test"
    args = ["evaluate", str(checkpoint), "--data", "synthetic:8:0", "--out", str(out)]
    assert main([*args, "--split", "test"]) == 2
    err = capsys.readouterr().err
    assert "--split test: none of the" in err and "synthetic:8:0" in err
    assert "test_fraction=0" in err and "data.test_fraction > 0" in err
    assert main([*args, "--split", "val", "--json"]) == 0
    assert (
        main(
            [
                "evaluate",
                "--predictions",
                "p.parquet",
                "--data",
                "x",
                "--out",
                "o",
                "--split",
                "val",
            ]
        )
        == 2
    )
    assert "a predictions file has no training split" in capsys.readouterr().err


def test_a_split_evaluation_reads_the_checkpoint_once(
    three_way: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Model, settings, sample settings and split come from one unpickling of the file."""
    import torch

    read: list[Path] = []
    load = torch.load

    def counting_load(f: Any, *args: Any, **kwargs: Any) -> Any:
        read.append(Path(f))
        return load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting_load)
    options = EvaluationOptions(split="val")
    summary = evaluate_checkpoint(three_way, f"synthetic:{SCENES}:0", tmp_path / "val", options)
    assert summary is not None and summary.settings.split.side == "val"
    assert read == [Path(three_way)]
