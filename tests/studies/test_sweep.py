"""`ontrack sweep` end to end on a tiny budget: train, evaluate, report, curve, resume."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from ontrack.cli import main
from ontrack.formats.evaluation.reading import load_evaluation
from ontrack.reporting import build_report
from ontrack.studies.sweep import SweepError, run_sweep

TINY = [
    "model=autobots_tiny",
    "data.synthetic_scenes=12",
    "data.batch_size=6",
    "data.val_fraction=0.5",
    "trainer.enable_progress_bar=false",
    "trainer.max_steps=2",
    "trainer.num_threads=1",
]
TEST = "synthetic:6:4242"


pytestmark = pytest.mark.usefixtures("single_thread")


def test_sweep_trains_evaluates_reports_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    first = run_sweep(out, alphas=[0.5, 0.0], test_source=TEST, overrides=TINY)
    assert first.trained == ["alpha-0", "alpha-0.5"]
    assert first.evaluated == ["alpha-0", "alpha-0.5"]
    assert {p.name for p in first.files} == {"report.md", "report.csv", "curve.png"}
    for slug, alpha in (("alpha-0", 0.0), ("alpha-0.5", 0.5)):
        run = json.loads((out / "runs" / slug / "metrics.json").read_text())
        assert run["global_step"] == 2  # equal budgets
        e = load_evaluation(out / "evaluations" / slug)
        assert len(e) == 6 and e.settings["data"] == TEST
        aux = e.settings["run_config"]["aux"]
        assert (aux["type"], aux["weights"]["alpha"] if alpha else 0.0) == (
            "offroad" if alpha else "none",
            alpha,
        )
    rows = list(csv.DictReader(io.StringIO((out / "report.csv").read_text())))
    offroad = {r["model"]: r for r in rows if r["metric"] == "offroad"}
    assert set(offroad) == {"alpha=0 (no aux)", "alpha=0.5"}
    assert offroad["alpha=0 (no aux)"]["change_pct"] == ""  # the baseline
    base = load_evaluation(out / "evaluations" / "alpha-0").metrics["offroad"].mean()
    cand = load_evaluation(out / "evaluations" / "alpha-0.5").metrics["offroad"].mean()
    change = float(offroad["alpha=0.5"]["change_pct"])
    assert change == pytest.approx(100 * (cand - base) / base)
    assert (out / "curve.png").stat().st_size > 10_000
    # A scored model against itself: 0% change on every metric, an interval containing 0.
    scored = load_evaluation(out / "evaluations" / "alpha-0.5")
    self_report = build_report([scored, scored])
    assert self_report.rows[1].paired == 6 and not self_report.notes
    for metric, iv in self_report.rows[1].change.items():
        if iv.count:
            assert iv.estimate == 0.0 and iv.contains(0.0), metric
    report = (out / "report.md").read_text()

    # Rerun: nothing retrained, re-evaluated or rewritten.
    again = run_sweep(out, alphas=[0.0, 0.5], test_source=TEST, overrides=TINY)
    assert (again.trained, again.evaluated, again.files) == ([], [], [])
    assert (out / "report.md").read_text() == report

    # Another alpha: only it is trained; the new report goes next to the old one.
    more = run_sweep(out, alphas=[0.0, 0.5, 2.0], test_source=TEST, overrides=TINY)
    assert more.trained == ["alpha-2"] and more.evaluated == ["alpha-2"]
    assert {p.name for p in more.files} == {"report-2.md", "report-2.csv", "curve-2.png"}
    assert (out / "report.md").read_text() == report
    assert "alpha=2" in (out / "report-2.md").read_text()


def test_sweep_refuses_what_it_must_not_touch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    with pytest.raises(SweepError, match=r"holds no study\.json; choose a new --out"):
        run_sweep(foreign, alphas=[0.0], test_source=TEST, overrides=TINY)
    assert (foreign / "notes.txt").read_text() == "keep"
    with pytest.raises(SweepError, match=r"configuration error: .*trainer\.max_stepz"):
        run_sweep(
            tmp_path / "bad", alphas=[0.0], test_source=TEST, overrides=["trainer.max_stepz=3"]
        )
    assert not (tmp_path / "bad").exists()  # validated before anything is written
    with pytest.raises(SweepError, match="repeated values"):
        run_sweep(tmp_path / "rep", alphas=[0.1, 0.1], test_source=TEST)
    assert main(["sweep", "--alphas", "-1", "--test", TEST, "--out", "x"]) == 2
    assert "--alphas: expected non-negative weights, got -1.0" in capsys.readouterr().err
    # A study directory keeps its settings: another test source is refused.
    done = tmp_path / "done"
    done.mkdir()
    (done / "study.json").write_text(
        json.dumps({"kind": "sweep", "aux": "offroad", "test_source": "synthetic:9:1"})
    )
    with pytest.raises(SweepError, match="holds a study with other settings \\(test_source"):
        run_sweep(done, alphas=[0.0], test_source=TEST, overrides=TINY)
