"""`ontrack study SPEC.yaml`: a tiny two-seed study end to end, resumed, and runs adopted."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ontrack.cli import main
from ontrack.formats.evaluation.reading import load_evaluation
from ontrack.studies.spec import load_spec, run_spec

SPEC = Path(__file__).parent / "specs" / "tiny_study.yaml"
DOCS = Path(__file__).parents[2] / "docs" / "experiments"


pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny spec trained and reported by the command (2 seeds x 3 rows, 2 steps each)."""
    out = tmp_path_factory.mktemp("study") / "tiny"
    assert main(["study", str(SPEC), "--out", str(out), "--jobs", "1"]) == 0
    return out


def test_study_trains_every_row_and_seed_in_the_fixed_layout(study: Path) -> None:
    runs = sorted(p.name for p in (study / "runs").iterdir())
    assert runs == [f"{s}-s{k}" for s in ("tiny", "tiny_diversity_ft", "tiny_ft") for k in (0, 1)]
    for k in (0, 1):
        config = (study / "runs" / f"tiny-s{k}" / "config.yaml").read_text()
        assert f"seed: {k}\n" in config
        base = study / "runs" / f"tiny-s{k}" / "checkpoints" / "last.ckpt"
        for slug in ("tiny_ft", "tiny_diversity_ft"):
            ft = (study / "runs" / f"{slug}-s{k}" / "config.yaml").read_text()
            assert f"checkpoint: {base.resolve()}" in ft  # the same seed's baseline
            assert f"seed: {k}\n" in ft
        e = load_evaluation(study / "evaluations" / f"tiny-s{k}")
        assert len(e) == 6 and e.settings.data == "synthetic:6:4242"
    assert (study / "cache").is_dir()  # ${out}/cache of the spec's shared overrides


def test_study_report_is_across_seeds_against_each_rows_baseline(study: Path) -> None:
    rows = list(csv.DictReader(io.StringIO((study / "report.csv").read_text())))
    min_ade = {r["model"]: r for r in rows if r["table"] == "table1" and r["metric"] == "min_ade"}
    per_seed = [
        float(load_evaluation(study / "evaluations" / f"tiny-s{k}").metrics["min_ade"].mean())
        for k in (0, 1)
    ]
    assert float(min_ade["Tiny"]["estimate"]) == pytest.approx(np.mean(per_seed))
    assert min_ade["Tiny"]["count"] == "2"  # seeds
    assert min_ade["Tiny (ft)"]["against"] == "Tiny"
    assert min_ade["Tiny + Diversity (ft)"]["against"] == "Tiny (ft)"
    pooled = [r for r in rows if r["table"] == "table1_pooled" and r["metric"] == "min_ade"]
    assert {r["model"]: r["change_count"] for r in pooled} == {
        "Tiny (ft)": "12",  # (seed, sample) pairs
        "Tiny + Diversity (ft)": "12",
    }
    report = (study / "report.md").read_text()
    assert report.startswith("# Tiny study (tests) (baseline: Tiny)")
    assert "| Tiny + Diversity (ft) | Tiny (ft) | Offroad | " in report
    assert "| PASS |" in report and "| FAIL |" in report  # the two checks


def test_study_resumes_and_a_new_study_adopts_copied_runs(study: Path, tmp_path: Path) -> None:
    report = (study / "report.md").read_text()
    again = run_spec(load_spec(SPEC, out=study), study)
    assert (again.trained, again.evaluated, again.files) == ([], [], [])
    assert (study / "report.md").read_text() == report
    # Changed checks: nothing is retrained or re-evaluated, the new report gets a fresh name.
    spec = load_spec(SPEC, out=study)
    spec.checks = spec.checks[:1]
    changed = run_spec(spec, study)
    assert (changed.trained, changed.evaluated) == ([], [])
    assert [p.name for p in changed.files] == ["report-2.md", "report-2.csv"]
    assert (study / "report.md").read_text() == report
    assert "| FAIL |" not in (study / "report-2.md").read_text()
    # A copied finished run is adopted: evaluated in the new study, not retrained.
    adopted = tmp_path / "adopt"
    (adopted / "runs").mkdir(parents=True)
    shutil.copytree(study / "runs" / "tiny-s0", adopted / "runs" / "tiny-s0")
    before = (adopted / "runs" / "tiny-s0" / "metrics.json").read_text()
    spec = load_spec(SPEC, out=adopted, seeds=[0])
    spec.runs, spec.checks = spec.runs[:1], []
    result = run_spec(spec, adopted)
    assert result.trained == [] and result.evaluated == ["tiny-s0"]
    assert (adopted / "runs" / "tiny-s0" / "metrics.json").read_text() == before
    assert json.loads((adopted / "study.json").read_text())["spec"] == "tiny_study"
    assert result.report is not None
    assert not [n for n in result.report.notes if "adopted" in n]  # the same recipe
    # A copied run of another recipe is still adopted, and the report says how it differs.
    other = tmp_path / "other"
    (other / "runs").mkdir(parents=True)
    shutil.copytree(study / "runs" / "tiny-s0", other / "runs" / "tiny-s0")
    spec = load_spec(SPEC, out=other, seeds=[0])
    spec.runs, spec.checks = spec.runs[:1], []
    spec.runs[0].overrides = [*spec.runs[0].overrides, "trainer.log_every_n_steps=7"]
    result = run_spec(spec, other)
    assert result.trained == [] and result.report is not None
    (note,) = [n for n in result.report.notes if "adopted" in n]
    assert note.startswith("adopted run tiny-s0 differs from its recipe")
    assert "trainer.log_every_n_steps: " in note and "-> 7" in note
    assert "adopted run tiny-s0 differs" in (other / "report.md").read_text()


def test_study_evaluates_with_its_attack_protocol(study: Path, tmp_path: Path) -> None:
    # the spec's protocol reaches every evaluation, the study record and the report's Table II;
    # copied runs, a fine-tuned one with its base included, are adopted as their own recipe
    adopted = tmp_path / "paper"
    (adopted / "runs").mkdir(parents=True)
    for slug in ("tiny-s0", "tiny_ft-s0"):
        shutil.copytree(study / "runs" / slug, adopted / "runs" / slug)
    spec = load_spec(SPEC, out=adopted, seeds=[0])
    spec.runs, spec.checks = spec.runs[:2], []
    spec.attack, spec.attack_protocol = "smooth_turn:2", "paper"
    result = run_spec(spec, adopted)
    assert result.trained == [] and result.evaluated == ["tiny-s0", "tiny_ft-s0"]
    assert result.report is not None
    assert not [n for n in result.report.notes if "adopted" in n]
    summary = json.loads((adopted / "evaluations" / "tiny-s0" / "summary.json").read_text())
    assert summary["settings"]["attack_protocol"] == "paper"
    assert summary["settings"]["attack"] == ["smooth_turn:2"]
    assert json.loads((adopted / "study.json").read_text())["attack_protocol"] == "paper"
    assert "Table II (paper protocol)" in (adopted / "report.md").read_text()


def test_study_refuses_a_directory_with_other_files(tmp_path: Path) -> None:
    out = tmp_path / "mine"
    (out / "runs" / "someone-else").mkdir(parents=True)
    code = main(["study", str(SPEC), "--out", str(out)])
    assert code == 2
    assert (out / "runs" / "someone-else").is_dir()


@pytest.mark.parametrize("name", sorted(p.name for p in DOCS.glob("*.yaml")))
def test_shipped_specs_compose(name: str, tmp_path: Path) -> None:
    from ontrack.studies.spec import expand_runs
    from ontrack.training.run import prepare_run

    spec = load_spec(DOCS / name, out=tmp_path)
    assert len(spec.seeds) >= 3
    for run in expand_runs(spec)[: len(spec.runs)]:
        prepare_run([*spec.shared, *run.overrides, f"run_dir={tmp_path / run.slug}"])
