"""`ontrack report` on hand-made evaluation directories, against hand computations."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from ontrack.cli import main
from ontrack.formats.evaluation.reading import EvaluationFormatError, load_evaluation
from ontrack.reporting import build_report, render
from tests.evaluation_files import write_evaluation

N = 40


def _base_metrics(rng: np.random.Generator, n: int = N) -> dict[str, np.ndarray]:
    return {
        "min_ade": rng.uniform(0.5, 2.0, n),
        "min_fde": rng.uniform(1.0, 4.0, n),
        "miss_rate": (rng.uniform(size=n) < 0.3).astype(float),
        "offroad": rng.uniform(0.0, 3.0, n),
        "direction": rng.uniform(0.0, 6.0, n),
        "diversity": rng.uniform(20.0, 80.0, n),
    }


def _ids(n: int = N, start: int = 0) -> list[str]:
    return [f"scene{i}/7@20" for i in range(start, start + n)]


def test_table1_values_and_paired_changes(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    ids = _ids()
    base = _base_metrics(rng)
    base["direction"][3] = np.nan  # undefined for one sample: left out of means and pairs
    cand = {k: v.copy() for k, v in base.items()}
    cand["offroad"] = 0.5 * base["offroad"]  # every resample: exactly -50%
    cand["min_ade"] = base["min_ade"] + 0.1
    order = rng.permutation(N)  # rows in another order: pairing goes by sample_id
    write_evaluation(tmp_path / "a", ids, base, name="AutoBots")
    write_evaluation(
        tmp_path / "b",
        [ids[i] for i in order],
        {k: v[order] for k, v in cand.items()},
        name="AutoBots + Offroad",
    )
    report = build_report([load_evaluation(tmp_path / "a"), load_evaluation(tmp_path / "b")])
    assert report.baseline == "AutoBots"
    assert [r.name for r in report.rows] == ["AutoBots", "AutoBots + Offroad"]
    assert report.metrics == [
        "min_ade",
        "min_fde",
        "miss_rate",
        "offroad",
        "direction",
        "diversity",
    ]
    a, b = report.rows
    for m in report.metrics:
        assert a.values[m].estimate == pytest.approx(np.nanmean(base[m]), rel=1e-12)
        assert b.values[m].estimate == pytest.approx(np.nanmean(cand[m]), rel=1e-12)
    assert a.values["direction"].count == N - 1
    off = b.change["offroad"]
    assert (off.estimate, off.low, off.high) == pytest.approx((-50.0, -50.0, -50.0))
    expected = 100 * 0.1 / base["min_ade"].mean()
    ade = b.change["min_ade"]
    assert ade.estimate == pytest.approx(expected)
    assert ade.low <= expected <= ade.high
    assert b.change["direction"].count == N - 1
    assert b.change["min_fde"].estimate == 0.0 and b.change["min_fde"].contains(0.0)
    assert b.paired == N and not report.notes


def test_model_against_itself_is_zero_change(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    d = write_evaluation(tmp_path / "m", _ids(), _base_metrics(rng), name="model")
    report = build_report([load_evaluation(d), load_evaluation(d)])
    assert [r.name for r in report.rows] == ["model", "model (2)"]
    for m, iv in report.rows[1].change.items():
        assert iv.estimate == 0.0, m
        assert iv.contains(0.0), m
    assert "+0.0% [+0.0, +0.0]" in render(report, "md")


def test_mismatched_samples_note_and_common_samples(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    base = _base_metrics(rng)
    other = _base_metrics(rng, 30)
    write_evaluation(tmp_path / "a", _ids(), base, name="A")
    write_evaluation(tmp_path / "b", _ids(30, start=25), other, name="B")  # 15 in common
    report = build_report(
        [load_evaluation(tmp_path / "b"), load_evaluation(tmp_path / "a")], baseline="A"
    )
    assert report.rows[0].name == "A"
    b = report.rows[1]
    assert b.paired == 15 and b.samples == 30
    assert report.notes == [
        "B and A did not evaluate the same samples (30 and 40); its changes use the 15 "
        "samples both evaluated"
    ]
    mb, mo = base["min_fde"][25:40].mean(), other["min_fde"][:15].mean()
    assert b.change["min_fde"].estimate == pytest.approx(100 * (mo - mb) / mb)
    assert b.change["min_fde"].count == 15
    assert "did not evaluate the same samples" in render(report, "md")


def _attacked(tmp_path: Path, name: str, scale: float, rng: np.random.Generator) -> Path:
    ids, kinds, powers, off = [], [], [], []
    originals = rng.uniform(0.0, 1.0, 10)
    for i, o in enumerate(originals):
        sid = f"s{i}/1@20"
        ids.append(sid)
        kinds.append("none")
        powers.append(0.0)
        off.append(o)
        for kind in ("smooth_turn", "ripple_road"):
            for power in (-1.0, 2.0):
                ids.append(sid)
                kinds.append(kind)
                powers.append(power)
                off.append(scale * (o + abs(power) + (kind == "ripple_road")))
    n = len(ids)
    metrics = {m: rng.uniform(0.5, 1.5, n) for m in ("min_ade", "min_fde", "miss_rate")}
    metrics.update(offroad=np.array(off), direction=np.ones(n), diversity=np.ones(n))
    return write_evaluation(
        tmp_path / name, ids, metrics, name=name, attack_kind=kinds, attack_power=powers
    )


def test_table2_layout_from_attacked_rows(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    a = load_evaluation(_attacked(tmp_path, "base", 1.0, rng))
    b = load_evaluation(_attacked(tmp_path, "robust", 0.5, rng))
    report = build_report([a, b], attack_detail="kind")
    assert [r.name for r in report.attack_rows] == ["base", "robust"]
    row = report.attack_rows[0]
    off = a.metrics["offroad"]
    orig = a.attack_kind == "none"
    assert row.original.estimate == pytest.approx(off[orig].mean())
    assert row.attacked.estimate == pytest.approx(off[~orig].mean())
    # The attacked interval resamples whole samples (10), not the 40 (sample, variant) rows.
    assert row.original.count == 10 and row.attacked.count == 10
    # Table I uses the original rows only.
    assert report.rows[0].values["offroad"].estimate == pytest.approx(off[orig].mean())
    # Per sample: attacked mean = original + mean(|p|) + 0.5 = original + 2.
    o = off[orig]
    assert row.increase.estimate == pytest.approx(100 * 2.0 / o.mean())
    ripple = a.attack_kind == "ripple_road"
    assert row.detail["ripple_road"].estimate == pytest.approx(off[ripple].mean())
    assert set(row.detail) == {"ripple_road", "smooth_turn"}
    assert row.change is None
    # Every attacked row of "robust" is half the baseline's own -> -50% whatever the originals.
    rb = report.attack_rows[1]
    assert rb.change is not None
    base_att = off[~orig].mean()
    rob_att = b.metrics["offroad"][b.attack_kind != "none"]
    assert rb.change.estimate == pytest.approx(100 * (rob_att.mean() - base_att) / base_att)
    assert rb.change.count == 10  # paired over samples (each: its mean over the variants)
    md = render(report, "md")
    assert "## Table II" in md and "ripple_road" in md
    with_paper = build_report([a, b], paper="av2")
    md = render(with_paper, "md")
    assert "## The paper's Table II (av2, Offroad; paper protocol)" in md
    # (1.01 - 0.21) / 0.21 and (1.01 - 1.19) / 1.19
    assert "| AutoBots + Offroad | 0.210 | 1.010 | +381% | -15% |" in md
    rows = list(csv.DictReader(io.StringIO(render(with_paper, "csv"))))
    attacked = {r["model"]: r for r in rows if r["metric"] == "offroad_attacked"}
    assert float(attacked["base"]["estimate"]) == pytest.approx(base_att)
    assert float(attacked["robust"]["change_pct"]) == pytest.approx(rb.change.estimate)
    power = build_report([a], attack_detail="power").attack_rows[0].detail
    assert set(power) == {"smooth_turn:-1", "smooth_turn:+2", "ripple_road:-1", "ripple_road:+2"}
    sel = (a.attack_kind == "smooth_turn") & (a.attack_power == 2.0)
    assert power["smooth_turn:+2"].estimate == pytest.approx(off[sel].mean())


def test_attack_detail_resamples_whole_samples(tmp_path: Path) -> None:
    # A sample's variants of one kind move together (same scene, same inputs): the interval of
    # a kind must come from the 10 samples, not from its 20 (sample, power) rows.
    from ontrack.scoring.stats import bootstrap_mean

    rng = np.random.default_rng(11)
    per_sample = rng.gamma(2.0, 2.0, 10)
    ids, kinds, powers, off = [], [], [], []
    for i, value in enumerate(per_sample):
        for kind, power in (("none", 0.0), ("double_turn", -1.0), ("double_turn", 2.0)):
            ids.append(f"s{i}")
            kinds.append(kind)
            powers.append(power)
            off.append(value if kind == "none" else value + 0.1 * power)
    n = len(ids)
    metrics = {"min_ade": np.ones(n), "offroad": np.array(off)}
    e = load_evaluation(
        write_evaluation(tmp_path / "e", ids, metrics, attack_kind=kinds, attack_power=powers)
    )
    kind = build_report([e], attack_detail="kind").attack_rows[0].detail["double_turn"]
    expected = bootstrap_mean(per_sample + 0.05)  # each sample's mean over its two powers
    assert kind.count == 10
    assert kind.estimate == pytest.approx(expected.estimate)
    assert (kind.low, kind.high) == pytest.approx((expected.low, expected.high))
    rows_only = bootstrap_mean(np.array(off)[np.array(kinds) != "none"])
    assert kind.high - kind.low > 1.2 * (rows_only.high - rows_only.low)


def test_formats_and_paper_numbers(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    metrics = _base_metrics(rng)
    metrics["offroad_mode_rate"] = rng.uniform(size=N)
    metrics["maneuver_coverage"] = np.full(N, np.nan)  # not defined anywhere: column hidden
    write_evaluation(tmp_path / "a", _ids(), metrics, name="my_model")
    report = build_report([load_evaluation(tmp_path / "a")], paper="nuscenes")
    assert "offroad_mode_rate" in report.metrics and "maneuver_coverage" not in report.metrics
    md = render(report, "md")
    assert "| model | samples | minADE | minFDE | MR | Offroad | Direction | Diversity |" in md
    # The paper's AutoBots + Offroad row with its change against AutoBots (1.09 vs 1.93).
    assert "| AutoBots + Offroad | 1.260 (-1%) | 2.650 (-2%) | 0.410 (-5%) | 1.090 (-44%)" in md
    rows = list(csv.DictReader(io.StringIO(render(report, "csv"))))
    ours = {r["metric"]: r for r in rows if r["table"] == "table1"}
    assert float(ours["offroad"]["estimate"]) == pytest.approx(metrics["offroad"].mean())
    assert int(ours["offroad"]["count"]) == N
    low, high = float(ours["offroad"]["low"]), float(ours["offroad"]["high"])
    assert low < metrics["offroad"].mean() < high
    paper = [r for r in rows if r["table"] == "paper_table1_nuscenes"]
    assert len(paper) == 60
    tex = render(report, "tex")
    assert r"\begin{tabular}" in tex and r"my\_model" in tex and r"\%" in tex


def test_report_command_writes_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(5)
    a = write_evaluation(tmp_path / "a", _ids(), _base_metrics(rng))
    b = write_evaluation(tmp_path / "b", _ids(), _base_metrics(rng))
    out = tmp_path / "r" / "report.csv"
    assert main(["report", str(a), str(b), "--out", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("table,model,metric,estimate")
    assert "Table I: change against a" in capsys.readouterr().out
    assert main(["report", str(a), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_text() == text
    assert main(["report", str(a), str(b), "--baseline", "zzz"]) == 2
    assert "--baseline: no evaluation named 'zzz' (names: a, b" in capsys.readouterr().err


def test_bad_inputs_name_file_and_column(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    with pytest.raises(EvaluationFormatError, match="not an evaluation directory"):
        load_evaluation(tmp_path / "nothing")
    d = write_evaluation(tmp_path / "nosum", _ids(), _base_metrics(rng))
    (d / "summary.json").unlink()
    with pytest.raises(EvaluationFormatError, match=r"nosum/summary.json: missing"):
        load_evaluation(d)
    d = write_evaluation(tmp_path / "badjson", _ids(), _base_metrics(rng))
    (d / "summary.json").write_text("{not json")
    with pytest.raises(EvaluationFormatError, match=r"badjson/summary.json: not valid JSON"):
        load_evaluation(d)
    d = write_evaluation(tmp_path / "nokey", _ids(), _base_metrics(rng), drop=["attack_kind"])
    with pytest.raises(
        EvaluationFormatError, match=r"nokey/per_sample.parquet: column 'attack_kind' is missing"
    ):
        load_evaluation(d)
    dup = _ids()
    dup[5] = dup[4]
    d = write_evaluation(tmp_path / "dup", dup, _base_metrics(rng))
    with pytest.raises(EvaluationFormatError, match=r"duplicate key 'scene4/7@20\|none\|0'"):
        load_evaluation(d)
    d = write_evaluation(
        tmp_path / "text",
        _ids(),
        _base_metrics(rng),
        extra_columns={"min_ade_label": pa.array(["x"] * N)},
    )
    with pytest.raises(
        EvaluationFormatError, match=r"column 'min_ade_label': expected a float metric column"
    ):
        load_evaluation(d)
    d = write_evaluation(tmp_path / "nosum2", _ids(), {"min_ade": np.ones(N)})
    report = build_report([load_evaluation(d)])
    assert any("no 'offroad' column" in n for n in report.notes)
    assert math.isnan(report.rows[0].values["offroad"].estimate)
    assert "n/a" in render(report, "md")


def test_report_columns_are_the_registry_metrics_with_its_labels() -> None:
    from ontrack.metrics import METRIC_REGISTRY, PAPER_METRICS
    from ontrack.reporting import COLUMNS
    from ontrack.reporting.tables import COLUMN_ORDER

    assert sorted(COLUMN_ORDER) == sorted(METRIC_REGISTRY)  # no metric left out of reports
    assert COLUMN_ORDER[: len(PAPER_METRICS)] == PAPER_METRICS
    assert [COLUMNS[m] for m in PAPER_METRICS] == [
        "minADE", "minFDE", "MR", "Offroad", "Direction", "Diversity"
    ]  # fmt: skip  # the paper's own column names
    assert all(COLUMNS[m] == spec.label for m, spec in METRIC_REGISTRY.items())


def _s_attack_table(sor_scale: float) -> tuple[list[str], dict[str, np.ndarray], list, list]:
    """Two samples, their original rows and four variants, with hand-chosen SOR / HOR."""
    nan = math.nan
    rows = [  # sample, kind, power, SOR, HOR
        ("a", "none", 0.0, 0.0, 0.0),
        ("a", "smooth_turn", -1.0, 0.2, 1.0),
        ("a", "smooth_turn", 2.0, 0.5, 1.0),
        ("a", "ripple_road", 3.0, 0.3, 1.0),
        ("a", "ripple_road", -3.0, 0.0, 0.0),
        ("b", "none", 0.0, 0.1, 1.0),
        ("b", "smooth_turn", -1.0, 0.0, 0.0),
        ("b", "smooth_turn", 2.0, nan, nan),  # not defined (no map): left out
        ("b", "ripple_road", 3.0, 0.4, 1.0),
        ("b", "ripple_road", -3.0, 0.6, 1.0),
    ]
    from ontrack.metrics import METRICS

    metrics = {m: np.full(len(rows), nan) for m in METRICS}
    metrics["offroad"] = np.arange(len(rows), dtype=np.float64)
    metrics["top_mode_offroad_point_rate"] = sor_scale * np.array([r[3] for r in rows])
    metrics["top_mode_offroad_rate"] = np.array([r[4] for r in rows])
    return [f"{r[0]}/7@20" for r in rows], metrics, [r[1] for r in rows], [r[2] for r in rows]


def test_s_attack_worst_case_over_powers_by_hand(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from ontrack.scoring.summary import summarise_attack

    settings = {"attack_protocol": "s-attack", "speed_correction": True}
    paths = []
    for name, scale in (("base", 1.0), ("robust", 0.5)):
        ids, metrics, kinds, powers = _s_attack_table(scale)
        paths.append(write_evaluation(tmp_path / name, ids, metrics, attack_kind=kinds,
                                      attack_power=powers, settings=settings))  # fmt: skip
    # Per sample the maximum over the powers, then the mean over the two samples:
    # SOR all a 0.5, b 0.6; smooth_turn a 0.5, b 0.0; ripple_road a 0.3, b 0.6.
    # HOR all a 1, b 1; smooth_turn a 1, b 0; ripple_road a 1, b 1. Original SOR 0, 0.1; HOR 0, 1.
    summary = summarise_attack(pq.read_table(paths[0] / "per_sample.parquet"))
    assert summary is not None
    sor, hor = summary["worst_case"]["sor"], summary["worst_case"]["hor"]
    assert sor["metric"] == "top_mode_offroad_point_rate"
    assert hor["metric"] == "top_mode_offroad_rate"
    assert sor["all"]["estimate"] == pytest.approx(0.55) and sor["all"]["count"] == 2
    assert sor["per_kind"]["smooth_turn"]["estimate"] == pytest.approx(0.25)
    assert sor["per_kind"]["ripple_road"]["estimate"] == pytest.approx(0.45)
    assert hor["all"]["estimate"] == 1.0 and hor["per_kind"]["smooth_turn"]["estimate"] == 0.5
    report = build_report([load_evaluation(p) for p in paths])
    assert report.attack_protocol == "s-attack"
    base, robust = report.worst_case_rows
    assert base.original["sor"].estimate == pytest.approx(5.0)  # in %
    assert base.original["hor"].estimate == pytest.approx(50.0)
    assert base.worst["sor"].estimate == pytest.approx(55.0)
    assert base.worst["hor"].estimate == pytest.approx(100.0)
    assert base.per_kind["smooth_turn"]["sor"].estimate == pytest.approx(25.0)
    assert base.per_kind["ripple_road"]["sor"].estimate == pytest.approx(45.0)
    assert base.per_kind["smooth_turn"]["hor"].estimate == pytest.approx(50.0)
    assert list(base.per_kind) == ["smooth_turn", "ripple_road"] and not base.change
    assert robust.worst["sor"].estimate == pytest.approx(27.5)
    change = robust.change["sor"]  # every sample's worst SOR halved: exactly -50%
    assert (change.estimate, change.low, change.high) == pytest.approx((-50.0, -50.0, -50.0))
    assert robust.change["hor"].estimate == 0.0
    md = render(report, "md")
    assert "Table II (s-attack protocol): SOR / HOR of the most probable mode, %" in md
    table = list(csv.DictReader(io.StringIO(render(report, "csv"))))
    worst = {(r["model"], r["metric"]): r for r in table if r["table"] == "table2_worst"}
    assert float(worst["base", "sor_attacked"]["estimate"]) == pytest.approx(55.0)
    assert float(worst["base", "hor_attacked[smooth_turn]"]["estimate"]) == pytest.approx(50.0)
    assert float(worst["robust", "sor_attacked"]["change_pct"]) == pytest.approx(-50.0)
    assert worst["robust", "sor_attacked"]["against"] == "base"
    assert all(r["attack_protocol"] == "s-attack" for r in worst.values())
    # Other protocols have no worst-case table (their Table II is the Offroad mean).
    ids, metrics, kinds, powers = _s_attack_table(1.0)
    other = {"attack_protocol": "faithful"}
    faithful = write_evaluation(tmp_path / "faithful", ids, metrics, attack_kind=kinds,
                                attack_power=powers, settings=other)  # fmt: skip
    assert not build_report([load_evaluation(faithful)]).worst_case_rows
