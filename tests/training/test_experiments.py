"""The experiments script is a list of runs for the study machinery of ``ontrack sweep``."""

from __future__ import annotations

from pathlib import Path

import pytest

from ontrack.training.experiments import paper_table, paper_table_runs
from ontrack.training.run import prepare_run


def test_paper_table_runs_equal_budgets_and_finetuning() -> None:
    runs = paper_table_runs(steps=7, finetune_steps=3)
    assert runs[0].name == "AutoBots" and "aux=none" in runs[0].overrides
    assert len({r.slug for r in runs}) == len(runs) == 8
    for r in runs:
        settings, _ = prepare_run([*r.overrides, "run_dir=x"])
        if r.finetune_from is None:
            assert settings.trainer.max_steps == 7
        else:
            assert r.finetune_from == "autobots" and "finetune.max_steps=3" in r.overrides
    assert [r.slug for r in paper_table_runs(parts=["wayformer"])] == [
        "autobots",
        "wayformer",
        "wayformer_offroad",
    ]
    with pytest.raises(ValueError, match="parts: unknown"):
        paper_table_runs(parts=["sweep"])


def test_paper_table_fine_tunes_from_the_trained_baseline(tmp_path: Path) -> None:
    result = paper_table(
        tmp_path / "table", scenes=12, test_scenes=4, steps=2, finetune_steps=1, parts=["finetune"]
    )
    assert result.trained == ["autobots", "autobots_ft", "autobots_diversity_ft", "autobots_all_ft"]
    base = tmp_path / "table" / "runs" / "autobots" / "checkpoints" / "last.ckpt"
    for slug in result.trained[1:]:
        config = (tmp_path / "table" / "runs" / slug / "config.yaml").read_text()
        assert f"checkpoint: {base.resolve()}" in config
    report = (tmp_path / "table" / "report.md").read_text()
    assert "| AutoBots + All (ft) | 4 |" in report
