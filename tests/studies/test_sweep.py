"""`ontrack sweep`: the loss-weight study as a one-seed spec: train, evaluate, report, resume."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from ontrack.cli import main
from ontrack.formats.evaluation.reading import load_evaluation
from ontrack.reporting import build_report
from ontrack.studies.runner import StudyError
from ontrack.studies.spec import SpecError, load_spec, spec_yaml, sweep_spec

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


def _sweep(out: Path, *alphas: str) -> int:
    return main(["sweep", "--alphas", *alphas, "--test", TEST, "--out", str(out), *TINY])


def test_sweep_trains_evaluates_reports_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    assert _sweep(out, "0.5", "0") == 0
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["alpha-0-s0", "alpha-0.5-s0"]
    for slug, alpha in (("alpha-0-s0", 0.0), ("alpha-0.5-s0", 0.5)):
        run = json.loads((out / "runs" / slug / "metrics.json").read_text())
        assert run["global_step"] == 2  # equal budgets
        e = load_evaluation(out / "evaluations" / slug)
        assert len(e) == 6 and e.settings.data == TEST
        aux = e.settings.run_config["aux"]
        assert (aux["type"], aux["weights"]["alpha"] if alpha else 0.0) == (
            "offroad" if alpha else "none",
            alpha,
        )
    rows = list(csv.DictReader(io.StringIO((out / "report.csv").read_text())))
    offroad = {r["model"]: r for r in rows if r["table"] == "table1" and r["metric"] == "offroad"}
    assert set(offroad) == {"alpha=0 (no aux)", "alpha=0.5"}
    assert offroad["alpha=0.5"]["against"] == "alpha=0 (no aux)"  # the smallest alpha
    base = load_evaluation(out / "evaluations" / "alpha-0-s0").metrics["offroad"].mean()
    cand = load_evaluation(out / "evaluations" / "alpha-0.5-s0").metrics["offroad"].mean()
    change = float(offroad["alpha=0.5"]["change_pct"])
    assert change == pytest.approx(100 * (cand - base) / base)
    assert (out / "curve.png").stat().st_size > 10_000
    # A scored model against itself: 0% change on every metric, an interval containing 0.
    scored = load_evaluation(out / "evaluations" / "alpha-0.5-s0")
    self_report = build_report([scored, scored])
    assert self_report.rows[1].paired == 6 and not self_report.notes
    for metric, iv in self_report.rows[1].change.items():
        if iv.count:
            assert iv.estimate == 0.0 and iv.contains(0.0), metric
    report = (out / "report.md").read_text()

    # Rerun: nothing retrained, re-evaluated or rewritten.
    record = (out / "study.json").read_text()  # rewritten with the same content
    files = [p for p in out.rglob("*") if p.is_file() and p.name != "study.json"]
    mtimes = {p: p.stat().st_mtime_ns for p in files}
    assert _sweep(out, "0", "0.5") == 0
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert (out / "study.json").read_text() == record
    assert not (out / "report-2.md").exists()

    # Another alpha: only it is trained; the new report goes next to the old one.
    assert _sweep(out, "0", "0.5", "2") == 0
    assert (out / "runs" / "alpha-2-s0").is_dir()
    assert {p.name for p in out.glob("*-2.*")} == {"report-2.md", "report-2.csv", "curve-2.png"}
    assert (out / "report.md").read_text() == report
    assert "alpha=2" in (out / "report-2.md").read_text()


def test_the_printed_spec_is_the_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    args = ["--test", TEST, "--out", str(out), "--aux", "direction", "--seeds", "0,1", *TINY]
    assert main(["sweep", "--alphas", "0.1", "0", *args, "--print-spec"]) == 0
    printed = tmp_path / "sweep.yaml"
    printed.write_text(capsys.readouterr().out)
    assert not out.exists()  # printing runs nothing
    expected = sweep_spec(
        [0.1, 0.0], test_source=TEST, out=out.resolve(), aux="direction", shared=TINY, seeds=[0, 1]
    )
    assert load_spec(printed, out=out.resolve()) == expected
    assert [r.overrides for r in expected.runs] == [
        ["aux=none"],
        ["aux=direction", "aux.weights.alpha=0.1"],
    ]
    assert spec_yaml(expected) == printed.read_text()


def test_sweep_refuses_what_it_must_not_touch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert _sweep(foreign, "0") == 2
    assert "holds no study.json; choose a new --out" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "keep"
    bad = tmp_path / "bad"
    assert (
        main(["sweep", "--alphas", "0", "--test", TEST, "--out", str(bad), "trainer.max_stepz=3"])
        == 2
    )
    assert "configuration error" in capsys.readouterr().err
    assert not bad.exists()  # validated before anything is written
    with pytest.raises(SpecError, match="repeated values"):
        sweep_spec([0.1, 0.1], test_source=TEST, out=tmp_path / "rep")
    assert main(["sweep", "--alphas", "-1", "--test", TEST, "--out", "x"]) == 2
    assert "--alphas: expected non-negative weights, got -1.0" in capsys.readouterr().err
    assert issubclass(SpecError, StudyError)
    # A study directory keeps its settings: another test source is refused.
    done = tmp_path / "done"
    done.mkdir()
    (done / "study.json").write_text(
        json.dumps({"kind": "study", "spec": "sweep-offroad", "test_source": "synthetic:9:1"})
    )
    assert _sweep(done, "0") == 2
    assert "holds a study with other settings (test_source" in capsys.readouterr().err
