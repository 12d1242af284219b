"""``ontrack evaluate --attack``: attacked rows next to the original ones, SOR / HOR, Table II.

A tiny checkpoint (two training steps) on real nuScenes samples; a few variants keep it fast.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ontrack.attack import parse_variants
from ontrack.cli import main
from ontrack.evaluate import EvaluationOptions, evaluate_checkpoint
from ontrack.formats.evaluation.files import (
    ATTACK_COLUMNS,
    ATTACKED_PREDICTIONS_FILE,
    AV2_SUBMISSION_COLUMNS,
    NO_ATTACK,
    SAMPLE_ID_COLUMN,
)
from ontrack.formats.evaluation.reading import Evaluation, load_evaluation
from ontrack.formats.evaluation.summary import Summary
from ontrack.metrics import METRICS
from ontrack.reporting import build_report, render

LIMIT = 3
VARIANTS = "smooth_turn:3,ripple_road:-2,ripple_road:2"
EXPECTED = [("smooth_turn", 3.0), ("ripple_road", -2.0), ("ripple_road", 2.0)]


@pytest.fixture(scope="module")
def evaluations(
    checkpoint: Path, sample_data: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path, Path, Summary]:
    data = str(sample_data / "nuscenes-prediction-samples")
    root = tmp_path_factory.mktemp("evals")
    options = EvaluationOptions(batch_size=2, limit=LIMIT)
    evaluate_checkpoint(checkpoint, data, root / "plain", options)
    attack = replace(options, attack=parse_variants(VARIANTS), speed_correction=True)
    summary = evaluate_checkpoint(checkpoint, data, root / "attacked", attack)
    assert summary is not None
    return data, root / "plain", root / "attacked", summary


def test_rows_per_variant_and_original_rows_equal_a_plain_evaluation(
    evaluations: tuple[str, Path, Path, Summary],
) -> None:
    _, plain, attacked, summary = evaluations
    rows = pq.read_table(attacked / "per_sample.parquet")
    base = pq.read_table(plain / "per_sample.parquet")
    assert rows.num_rows == LIMIT * (1 + len(EXPECTED))
    assert rows.column_names == base.column_names
    kinds = rows.column("attack_kind").to_pylist()
    powers = rows.column("attack_power").to_pylist()
    # Per sample: the original row, then the variants in the order asked.
    expected = [(NO_ATTACK, 0.0), *EXPECTED] * LIMIT
    assert list(zip(kinds, powers, strict=True)) == expected
    original = rows.filter(np.array([k == NO_ATTACK for k in kinds]))
    assert original.equals(base)  # bit for bit: the attack changes nothing of the original
    # Every attacked row is scored on its own (bent) scene: Offroad moves.
    off = np.asarray(rows.column("offroad").to_numpy(), np.float64).reshape(LIMIT, -1)
    assert np.all(np.isfinite(off))
    assert not np.allclose(off[:, 1:], off[:, :1])
    assert summary.settings.attack == ("smooth_turn:3", "ripple_road:-2", "ripple_road:2")
    assert summary.settings.speed_correction is True
    assert summary.counts.rows == rows.num_rows
    assert summary.counts.predictions_matched == LIMIT
    a = summary.attack
    assert a is not None
    assert a.counts.attacked_rows == LIMIT * len(EXPECTED)
    assert a.counts.speed_corrected == summary.counts.speed_corrected >= 0
    assert set(a.metrics.per_variant) == set(summary.settings.attack)
    assert set(a.metrics.overall) == set(METRICS)
    # per-variant values: the plain mean over that variant's rows
    ripple2 = off[:, 3]
    got = a.metrics.per_variant["ripple_road:2"]["offroad"].estimate
    assert got == pytest.approx(float(ripple2.mean()))
    # overall / per kind: per-sample means over the variants, then over samples
    ripple = a.metrics.per_kind["ripple_road"]["offroad"]
    assert ripple.estimate == pytest.approx(float(off[:, 2:].mean(1).mean()))
    assert ripple.count == LIMIT
    overall = a.metrics.overall["offroad"].estimate
    assert overall == pytest.approx(float(off[:, 1:].mean()))


def test_attacked_predictions_file(evaluations: tuple[str, Path, Path, Summary]) -> None:
    _, plain, attacked, _ = evaluations
    original = pq.read_table(attacked / "predictions.parquet")
    assert original.equals(pq.read_table(plain / "predictions.parquet"))
    bent = pq.read_table(attacked / ATTACKED_PREDICTIONS_FILE)
    assert bent.column_names == [*AV2_SUBMISSION_COLUMNS, SAMPLE_ID_COLUMN, *ATTACK_COLUMNS]
    assert bent.num_rows == original.num_rows * len(EXPECTED)
    assert NO_ATTACK not in set(bent.column("attack_kind").to_pylist())


def test_worst_case_sor_hor_by_hand(evaluations: tuple[str, Path, Path, Summary]) -> None:
    _, _, attacked, summary = evaluations
    rows = pq.read_table(attacked / "per_sample.parquet").to_pylist()
    assert summary.attack is not None
    worst = {"sor": summary.attack.sor, "hor": summary.attack.hor}
    # The benchmark's SOR / HOR: of the most probable mode.
    for key, column in (("sor", "top_mode_offroad_point_rate"), ("hor", "top_mode_offroad_rate")):
        assert worst[key].metric == column
        by_sample: dict[str, dict[str, float]] = {}
        for r in rows:
            if r["attack_kind"] == NO_ATTACK:
                continue
            per = by_sample.setdefault(r["sample_id"], {})
            kind = r["attack_kind"]
            per[kind] = max(per.get(kind, -math.inf), r[column])
            per["all"] = max(per.get("all", -math.inf), r[column])
        for scope in ("all", "smooth_turn", "ripple_road"):
            hand = sum(s[scope] for s in by_sample.values()) / len(by_sample)
            got = worst[key].all if scope == "all" else worst[key].per_kind[scope]
            assert got.estimate == pytest.approx(hand), (key, scope)
            assert got.count == LIMIT
    # HOR of one mode is 0 or 1: the per-row rate is a multiple of 1 / modes.
    for r in rows:
        assert r["offroad_mode_rate"] * r["num_modes"] == pytest.approx(
            round(r["offroad_mode_rate"] * r["num_modes"])
        )
        # a mode's off-road point fraction is at most its "any point off-road" indicator
        assert 0.0 <= r["offroad_point_rate"] <= r["offroad_mode_rate"] + 1e-12
        # one prediction: HOR is 0 or 1, and at least its SOR
        assert r["top_mode_offroad_rate"] in (0.0, 1.0)
        assert 0.0 <= r["top_mode_offroad_point_rate"] <= r["top_mode_offroad_rate"]


def test_report_table2_on_real_files(evaluations: tuple[str, Path, Path, Summary]) -> None:
    _, _, attacked, _ = evaluations
    e = load_evaluation(attacked)
    report = build_report([e, e], attack_detail="kind")
    row, twin = report.attack_rows
    off = e.metrics["offroad"].reshape(LIMIT, -1)
    assert row.original.estimate == pytest.approx(float(off[:, 0].mean()))
    assert row.attacked.estimate == pytest.approx(float(off[:, 1:].mean()))
    assert row.attacked.count == LIMIT
    per_sample = off[:, 1:].mean(1)
    assert row.increase.estimate == pytest.approx(
        100 * (per_sample.mean() - off[:, 0].mean()) / off[:, 0].mean()
    )
    assert twin.change is not None and twin.change.estimate == pytest.approx(0.0)
    assert set(row.detail) == {"smooth_turn", "ripple_road"}
    md = render(build_report([e], paper="nuscenes"), "md")
    assert "## Table II" in md and "The paper's Table II (nuscenes, Offroad; paper protocol)" in md


def test_attack_with_predictions_is_an_error(
    evaluations: tuple[str, Path, Path, Summary], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, plain, _, _ = evaluations
    code = main(
        [
            "evaluate",
            "--predictions",
            str(plain / "predictions.parquet"),
            "--data",
            data,
            "--out",
            str(tmp_path / "x"),
            "--attack",
            "all",
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "prediction files are scored on the original scenes only" in err
    assert not (tmp_path / "x").exists()


def test_plot_attacked_scene_next_to_original(
    evaluations: tuple[str, Path, Path, Summary], tmp_path: Path
) -> None:
    from ontrack.viz.plots import plot_scenes

    _, _, attacked, _ = evaluations
    e = load_evaluation(attacked)
    sid = str(e.sample_id[0])
    fig = plot_scenes([e], tmp_path / "bent.png", sample_ids=[sid], attack=("smooth_turn", 3.0))
    assert (tmp_path / "bent.png").stat().st_size > 0
    axes = fig.axes
    assert "smooth_turn:3" in axes[1].get_title()
    # The attacked panel draws other modes than the original one (predicted on the bent scene).
    lines0 = [ln.get_xydata() for ln in axes[0].lines]
    lines1 = [ln.get_xydata() for ln in axes[1].lines]
    assert len(lines0) == len(lines1)
    assert any(not np.allclose(a, b) for a, b in zip(lines0, lines1, strict=True))
    with pytest.raises(Exception, match="no predictions for the attack variant"):
        plot_scenes([e], tmp_path / "none.png", sample_ids=[sid], attack=("double_turn", 1.0))


def test_speed_correction_needs_attack(checkpoint: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--speed-correction: applies to attacked scenes"):
        EvaluationOptions(speed_correction=True)
    with pytest.raises(ValueError, match="attack variant 'sharp_turn:2'"):
        parse_variants("sharp_turn:2")
    for flags in (["--speed-correction"], ["--attack", "sharp_turn:2"]):
        out = tmp_path / "x"
        argv = ["evaluate", str(checkpoint), "--data", "synthetic:2:0", "--out", str(out)]
        assert main([*argv, *flags]) == 2
        assert not out.exists()


def test_the_paper_protocol_is_recorded_and_never_mixed_with_another(
    evaluations: tuple[str, Path, Path, Summary], checkpoint: Path, tmp_path: Path
) -> None:
    data, plain, faithful, summary = evaluations
    assert summary.settings.attack_protocol == "faithful"
    out = tmp_path / "paper"
    argv = ["evaluate", str(checkpoint), "--data", data, "--out", str(out), "--limit", str(LIMIT)]
    assert main([*argv, "--attack", VARIANTS, "--attack-protocol", "paper"]) == 0
    paper = load_evaluation(out)
    assert paper.settings.attack_protocol == "paper" and paper.attack_protocol == "paper"
    rows = pq.read_table(out / "per_sample.parquet")
    original = [k == NO_ATTACK for k in rows.column("attack_kind").to_pylist()]
    reference = pq.read_table(plain / "per_sample.parquet")
    # The original rows do not depend on the protocol; the attacked ones do (the paper
    # protocol leaves the ground truth where it was, the faithful one warps it).
    np.testing.assert_array_equal(
        np.asarray(rows.column("min_ade"))[original], np.asarray(reference.column("min_ade"))
    )
    faithful_ade = np.asarray(pq.read_table(faithful / "per_sample.parquet").column("min_ade"))
    assert not np.array_equal(np.asarray(rows.column("min_ade")), faithful_ade)
    # Every Table II title and CSV row carries the protocol; two protocols are not compared.
    report = build_report([paper])
    assert report.attack_protocol == "paper"
    assert "Table II (paper protocol)" in render(report, "md")
    table2 = [r for r in render(report, "csv").splitlines() if r.startswith("table2")]
    assert table2 and all(r.endswith(",paper") for r in table2)
    with pytest.raises(ValueError, match="attacked under different protocols"):
        build_report([load_evaluation(faithful), paper])
    # A plain evaluation records no protocol (it attacked nothing).
    assert load_evaluation(plain).settings.attack_protocol is None


def test_protocol_flags_are_checked() -> None:
    with pytest.raises(ValueError, match="--attack-protocol: applies to attacked scenes"):
        EvaluationOptions(attack_protocol="paper")
    with pytest.raises(ValueError, match="paper protocol never corrects the speed"):
        EvaluationOptions(attack=parse_variants("smooth_turn:1"), attack_protocol="paper",
                          speed_correction=True)  # fmt: skip
    every = parse_variants("all", "s-attack")
    s_attack = EvaluationOptions(attack=every, attack_protocol="s-attack")
    assert len(s_attack.attack) == 54 and s_attack.speed_correction is True
    with pytest.raises(ValueError, match="--attack-protocol s-attak: expected one of"):
        EvaluationOptions(attack=parse_variants("smooth_turn:1"), attack_protocol="s-attak")


def attack_counts(e: Evaluation) -> tuple[int, int]:
    """Attacked rows and speed-corrected rows of an evaluation's summary."""
    assert e.summary is not None and e.summary.attack is not None
    return e.summary.attack.counts.attacked_rows, e.summary.attack.counts.speed_corrected


def test_s_attack_protocol_end_to_end(
    evaluations: tuple[str, Path, Path, Summary], checkpoint: Path, tmp_path: Path
) -> None:
    """``--attack-protocol s-attack``: the speed correction always on, SOR / HOR worst cases of
    the most probable mode in the summary and in the report's Table II (in %)."""
    data, plain, faithful, _ = evaluations
    out = tmp_path / "s-attack"
    variants = "smooth_turn:9,double_turn:-9"
    argv = ["evaluate", str(checkpoint), "--data", data, "--out", str(out), "--limit", str(LIMIT)]
    assert main([*argv, "--attack", variants, "--attack-protocol", "s-attack"]) == 0
    e = load_evaluation(out)
    settings = e.settings
    assert settings.attack_protocol == "s-attack" and e.attack_protocol == "s-attack"
    assert settings.speed_correction is True  # always on, without --speed-correction
    assert settings.attack == ("smooth_turn:9", "double_turn:-9")
    assert e.summary is not None and e.summary.attack is not None
    # The faithful warp with the speed correction: the attacked rows equal a faithful
    # evaluation's with --speed-correction of the same variants.
    same = tmp_path / "faithful-corrected"
    argv_same = [*argv[:5], str(same), *argv[6:]]
    assert main([*argv_same, "--attack", variants, "--speed-correction"]) == 0
    table = pq.read_table(out / "per_sample.parquet")
    assert table.equals(pq.read_table(same / "per_sample.parquet"))
    assert attack_counts(e) == attack_counts(load_evaluation(same))
    # (These three targets drive below 1.2 m/s, under every limit: tests/attack/test_s_attack.py
    # shows faster ones slowed down.)
    rows = table.to_pylist()
    original = {r["sample_id"]: r for r in rows if r["attack_kind"] == NO_ATTACK}
    reference = {r["sample_id"]: r for r in pq.read_table(plain / "per_sample.parquet").to_pylist()}
    assert original == reference  # the original scenes do not depend on the protocol
    by_sample: dict[str, dict[str, float]] = {}
    for r in rows:
        if r["attack_kind"] != NO_ATTACK:
            worst = by_sample.setdefault(r["sample_id"], {"sor": -1.0, "hor": -1.0})
            worst["sor"] = max(worst["sor"], r["top_mode_offroad_point_rate"])
            worst["hor"] = max(worst["hor"], r["top_mode_offroad_rate"])
    attack = e.summary.attack
    for key, block in (("sor", attack.sor), ("hor", attack.hor)):
        hand = sum(w[key] for w in by_sample.values()) / LIMIT
        assert block.all.estimate == pytest.approx(hand) and block.all.count == LIMIT
    report = build_report([e])
    (row,) = report.worst_case_rows
    assert row.worst["sor"].estimate == pytest.approx(100 * attack.sor.all.estimate)
    assert row.per_kind["double_turn"]["hor"].estimate == pytest.approx(
        100 * attack.hor.per_kind["double_turn"].estimate
    )
    assert "Table II (s-attack protocol): SOR / HOR" in render(report, "md")
    with pytest.raises(ValueError, match="attacked under different protocols"):
        build_report([load_evaluation(faithful), e])
