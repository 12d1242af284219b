"""The experiments script is a list of runs for the study machinery of ``ontrack sweep``."""

from __future__ import annotations

import pytest

from ontrack.training.experiments import paper_table_runs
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
