"""The experiments script's reporting (the training itself is covered by the other tests)."""

from __future__ import annotations

import json
from pathlib import Path

from ontrack.training.experiments import _strip_option, report


def _row(alpha: float, offroad: float, ade: float) -> dict[str, object]:
    metrics = {"min_ade": ade, "min_fde": 2 * ade, "miss_rate": 0.5, "offroad": offroad}
    return {
        "metrics": metrics,
        "seconds": 10.0,
        "aux": {"original": 1.0, "alpha": alpha, "offroad": float(alpha > 0), "direction": 0.0},
    }


def test_report_merges_row_files_and_plots(tmp_path: Path) -> None:
    main = {"rows": {"AutoBots": _row(0, 8.0, 1.4), "AutoBots + Offroad": _row(0.01, 4.0, 1.35)}}
    main["settings"] = {"scenes": 10, "steps": 5, "finetune_steps": 2, "test_source": "s"}
    (tmp_path / "results.json").write_text(json.dumps(main))
    (tmp_path / "sweep.json").write_text(json.dumps({"AutoBots + Offroad a=0.1": _row(0.1, 1, 2)}))
    merged = report(tmp_path)
    assert list(merged["rows"]) == ["AutoBots", "AutoBots + Offroad", "AutoBots + Offroad a=0.1"]
    table = (tmp_path / "table.md").read_text()
    assert "| AutoBots + Offroad | 0.01 |" in table
    assert "alpha=0.01: Offroad -50%, minADE -3.6%" in table
    assert (tmp_path / "alpha_curve.png").stat().st_size > 1000


def test_strip_option() -> None:
    argv = ["paper-table", "--out", "d", "--parts", "a", "b", "--steps", "3"]
    assert _strip_option(argv, "--parts") == ["paper-table", "--out", "d", "--steps", "3"]
