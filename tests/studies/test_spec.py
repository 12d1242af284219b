"""Experiment specs: parsing errors name the key, seed expansion, the report across seeds."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ontrack.formats.evaluation.reading import Evaluation, load_evaluation
from ontrack.reporting import Check, SeedGroup, build_seed_report, render
from ontrack.studies.spec import SpecError, expand_runs, load_spec, run_slug, run_spec
from tests.evaluation_files import write_evaluation

SPEC = Path(__file__).parent / "specs" / "tiny_study.yaml"

GOOD = """\
name: s
test_source: synthetic:6:1
seeds: [0, 1, 2]
runs:
  - {name: A, slug: a, overrides: [aux=none]}
  - {name: B, slug: b, overrides: [aux=offroad], finetune_from: a}
"""


def _spec(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD + "seedz: [1]\n", r"spec\.yaml: Key 'seedz' not in 'ExperimentSpec'"),
        (
            GOOD + "  - {name: C, slug: c, finetune: a}\n",
            r"spec\.yaml: runs\[2\]: Key 'finetune' not in 'RunEntry'",
        ),
        (GOOD.replace("[0, 1, 2]", "[0, x]"), r"could not be converted to Integer.*seeds\[1\]"),
        (GOOD.replace("test_source: synthetic:6:1\n", ""), r"missing mandatory value: test_source"),
        (
            GOOD + "  - {name: C, overrides: []}\n",
            r"missing mandatory value: slug \(key runs\[2\]\.slug\)",
        ),
        (GOOD.replace("finetune_from: a", "finetune_from: z"), r"runs\[1\]\.finetune_from: 'z'"),
        (
            GOOD.replace("slug: b", "slug: a"),
            r"runs\[1\]\.slug: 'a' is already the slug of runs\[0\]",
        ),
        (GOOD + "checks:\n  - {row: a, metric: offroad}\n", r"checks\[0\]: expected change_at"),
        (
            GOOD + "checks:\n  - {row: b, metric: offroad, change_at_most: x}\n",
            r"checks\[0\]: Value 'x' of type 'str' could not be converted to Float",
        ),
        (GOOD + "attack: bogus\n", r"spec\.yaml: attack: "),
        (
            GOOD + "attack: all\nattack_protocol: released\n",
            r"attack_protocol: expected one of faithful, paper, s-attack, got 'released'",
        ),
        (GOOD + "attack_protocol: paper\n", r"attack_protocol: applies to attacked scenes"),
        ("- a\n- b\n", "expected a mapping"),
    ],
)
def test_spec_errors_name_the_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(SpecError, match=message):
        load_spec(_spec(tmp_path, text))


def test_seed_expansion_and_finetune_mapping(tmp_path: Path) -> None:
    spec = load_spec(SPEC, out=tmp_path / "study")
    assert spec.shared[4] == f"data.cache_dir={tmp_path / 'study'}/cache"  # ${out}
    runs = expand_runs(spec)
    assert [r.slug for r in runs] == [
        "tiny-s0",
        "tiny_ft-s0",
        "tiny_diversity_ft-s0",
        "tiny-s1",
        "tiny_ft-s1",
        "tiny_diversity_ft-s1",
    ]
    for r in runs:
        seed = int(r.slug.rsplit("-s", 1)[1])
        assert r.overrides[-1] == f"seed={seed}"  # after the row's own overrides
        assert r.finetune_from in (None, f"tiny-s{seed}")
    assert runs[2].overrides == (
        "finetune.max_steps=1",
        "aux=diversity",
        "aux.weights.alpha=0.05",
        "seed=0",
    )
    more = expand_runs(load_spec(SPEC, seeds=[3, 7, 9]))
    assert [r.slug for r in more if r.finetune_from] == [
        "tiny_ft-s3",
        "tiny_diversity_ft-s3",
        "tiny_ft-s7",
        "tiny_diversity_ft-s7",
        "tiny_ft-s9",
        "tiny_diversity_ft-s9",
    ]
    assert {r.finetune_from for r in more if r.finetune_from} == {"tiny-s3", "tiny-s7", "tiny-s9"}
    assert run_slug("a", 12) == "a-s12"
    with pytest.raises(SpecError, match=r"read for the study directory '\(none\)'"):
        run_spec(load_spec(SPEC), tmp_path / "elsewhere")
    assert not (tmp_path / "elsewhere").exists()


# ---------------------------------------------------------------- report across seeds

IDS = [f"scene{i}/7@19" for i in range(20)]


def _t_interval(values: list[float]) -> tuple[float, float, float]:
    """Mean and Student-t 95% interval, computed here from the definition."""
    a = np.asarray(values)
    half = stats.t.ppf(0.975, len(a) - 1) * a.std(ddof=1) / math.sqrt(len(a))
    return float(a.mean()), float(a.mean() - half), float(a.mean() + half)


def _fabricate(tmp_path: Path) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """Per row and seed, per-sample metric values (20 samples; cand seed 2 lacks one)."""
    rng = np.random.default_rng(5)
    data: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    for row, scale in (("base", 1.0), ("cand", 0.6), ("ctrl", 0.9), ("div", 1.2)):
        data[row] = {}
        for k in range(3):
            level = 1.0 + 0.3 * k  # seeds differ
            data[row][k] = {
                "offroad": scale * level * rng.uniform(1, 3, len(IDS)),
                "min_ade": level * rng.uniform(0.5, 1.5, len(IDS)),
            }
    return data


def _groups(tmp_path: Path, data: dict[str, dict[int, dict[str, np.ndarray]]]) -> list[SeedGroup]:
    evals: dict[str, dict[int, Evaluation]] = {}
    for row, seeds in data.items():
        evals[row] = {}
        for k, metrics in seeds.items():
            keep = slice(1, None) if (row, k) == ("cand", 2) else slice(None)
            path = write_evaluation(
                tmp_path / f"{row}-s{k}",
                IDS[keep],
                {m: v[keep] for m, v in metrics.items()},
                name=f"{row} (seed {k})",
            )
            evals[row][k] = load_evaluation(path)
    return [
        SeedGroup("Base", "base", evals["base"]),
        SeedGroup("Cand", "cand", evals["cand"]),
        SeedGroup("Ctrl", "ctrl", evals["ctrl"]),
        SeedGroup("Div", "div", evals["div"], baseline="ctrl"),
    ]


def test_seed_report_means_t_intervals_and_paired_changes(tmp_path: Path) -> None:
    data = _fabricate(tmp_path)
    groups = _groups(tmp_path, data)
    report = build_seed_report(groups, resamples=500)
    rows = {r.name: r for r in report.rows}
    # Means across seeds with the Student-t interval.
    for name, key in (("Base", "base"), ("Div", "div")):
        expected = _t_interval([float(data[key][k]["offroad"].mean()) for k in range(3)])
        iv = rows[name].values["offroad"]
        assert (iv.estimate, iv.low, iv.high) == pytest.approx(expected)
        assert iv.count == 3 and rows[name].seeds == 3
    cand2 = data["cand"][2]["min_ade"][1:].mean()
    expected = _t_interval(
        [float(data["cand"][k]["min_ade"].mean()) for k in range(2)] + [float(cand2)]
    )
    assert rows["Cand"].values["min_ade"].estimate == pytest.approx(expected[0])
    assert rows["Cand"].samples == 19  # the smallest per-seed count

    # (a) Change: mean of per-seed paired changes (seed 2 pairs the 19 common samples).
    def change(b: np.ndarray, c: np.ndarray) -> float:
        return 100 * (c.mean() - b.mean()) / b.mean()

    per_seed = [
        change(data["base"][k]["offroad"][s], data["cand"][k]["offroad"][s])
        for k, s in ((0, slice(None)), (1, slice(None)), (2, slice(1, None)))
    ]
    iv = rows["Cand"].change["offroad"]
    assert (iv.estimate, iv.low, iv.high) == pytest.approx(_t_interval(per_seed))
    assert rows["Cand"].against == "Base" and rows["Div"].against == "Ctrl"
    div = [change(data["ctrl"][k]["offroad"], data["div"][k]["offroad"]) for k in range(3)]
    assert rows["Div"].change["offroad"].estimate == pytest.approx(np.mean(div))
    assert rows["Base"].against is None and not rows["Base"].change
    # (b) Pooled paired bootstrap over the (seed, sample) pairs both evaluated.
    base = np.concatenate([data["base"][k]["offroad"][1 if k == 2 else 0 :] for k in range(3)])
    cand = np.concatenate([data["cand"][k]["offroad"][1 if k == 2 else 0 :] for k in range(3)])
    pooled = rows["Cand"].pooled["offroad"]
    assert rows["Cand"].paired == pooled.count == 59
    assert pooled.estimate == pytest.approx(change(base, cand))
    assert pooled.low < pooled.estimate < pooled.high
    # Rendered: the per-row baseline and both kinds of interval.
    md = render(report, "md")
    assert "| Div | 3 | Ctrl |" in md and "| Div | 60 | Ctrl |" in md
    assert "Student-t interval across seeds" in md and "pooled over seeds" in md
    table = list(csv.DictReader(io.StringIO(render(report, "csv"))))
    got = {(r["table"], r["model"], r["metric"]): r for r in table}
    assert float(got["table1_pooled", "Cand", "offroad"]["change_pct"]) == pytest.approx(
        pooled.estimate
    )
    assert got["table1", "Div", "offroad"]["against"] == "Ctrl"
    assert render(report, "tex").count(r"\begin{tabular}") == 3  # means, (a), (b)


def test_seed_report_checks_pass_fail_and_na(tmp_path: Path) -> None:
    groups = _groups(tmp_path, _fabricate(tmp_path))
    plain = build_seed_report(groups, resamples=200)
    iv = plain.rows[1].change["offroad"]
    checks = [
        Check("cand", "offroad", change_at_most=iv.estimate + 0.5),
        Check("cand", "offroad", change_at_least=iv.estimate + 0.5),
        Check("cand", "offroad", change_at_most=iv.low + 0.5, compare="low"),
        Check("cand", "offroad", change_at_most=iv.high - 0.5, compare="high"),
        Check("base", "offroad", change_at_most=0),  # the baseline has no change: n/a
    ]
    report = build_seed_report(groups, checks=checks, resamples=200)
    assert [c.passed for c in report.checks] == [True, False, True, False, None]
    md = render(report, "md")
    assert md.count("| PASS |") == 2 and md.count("| FAIL |") == 2 and "| n/a |" in md
    with pytest.raises(ValueError, match="checks: metric 'offroadd'"):
        build_seed_report(groups, checks=[Check("cand", "offroadd", change_at_most=0)])
    with pytest.raises(ValueError, match="checks: row 'nope'"):
        build_seed_report(groups, checks=[Check("nope", "offroad", change_at_most=0)])


def test_one_seed_shows_no_interval_across_seeds(tmp_path: Path) -> None:
    """A t-interval needs two seeds: with one, the table gives the estimate alone (not a
    zero-width interval that reads as certainty); the pooled bootstrap still has one."""
    data = {row: {0: seeds[0]} for row, seeds in _fabricate(tmp_path).items()}
    groups = _groups(tmp_path, data)[:2]
    report = build_seed_report(groups, resamples=200)
    change = report.rows[1].change["offroad"]
    assert change.count == 1
    md = render(report, "md")
    cand = [line for line in md.splitlines() if line.startswith("| Cand |")]
    assert len(cand) >= 3  # means, across-seed changes, pooled changes
    assert f"| {change.estimate:+.1f}% |" in cand[1]
    pooled = next(line for line in cand if "| 20 | Base |" in line)
    assert "% [" in pooled


def test_seed_report_table_ii_across_seeds(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    ids = IDS[:6]
    variants = [("smooth_turn", 1.0), ("ripple_road", -2.0)]
    values: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    groups = []
    for row, scale in (("base", 1.0), ("off", 0.5)):
        values[row], evals = {}, {}
        for k in range(3):
            orig = scale * rng.uniform(0, 2, len(ids))
            attacked = scale * rng.uniform(1, 4, (len(ids), len(variants)))
            values[row][k] = (orig, attacked)
            sample_ids = list(ids) + [s for s in ids for _ in variants]
            kinds = ["none"] * len(ids) + [v for _ in ids for v, _ in variants]
            powers = [0.0] * len(ids) + [p for _ in ids for _, p in variants]
            off = np.concatenate([orig, attacked.reshape(-1)])
            path = write_evaluation(
                tmp_path / f"{row}-s{k}",
                sample_ids,
                {"offroad": off, "min_ade": np.ones(len(off))},
                attack_kind=kinds,
                attack_power=powers,
            )
            evals[k] = load_evaluation(path)
        groups.append(SeedGroup(row, row, evals))
    report = build_seed_report(groups, resamples=200)
    base, off = report.attack_rows
    expected_attacked = _t_interval([float(values["off"][k][1].mean()) for k in range(3)])
    assert (off.attacked.estimate, off.attacked.low, off.attacked.high) == pytest.approx(
        expected_attacked
    )
    expected_original = _t_interval([float(values["off"][k][0].mean()) for k in range(3)])
    assert off.original.estimate == pytest.approx(expected_original[0])
    changes = [
        100
        * (values["off"][k][1].mean() - values["base"][k][1].mean())
        / values["base"][k][1].mean()
        for k in range(3)
    ]
    assert off.change is not None and off.change.estimate == pytest.approx(np.mean(changes))
    assert base.change is None and off.pooled is not None and off.pooled.count == 18
    checks = build_seed_report(
        groups, checks=[Check("off", "offroad_attacked", change_at_most=0)], resamples=200
    ).checks
    assert checks[0].passed is True and checks[0].change == off.change


def test_seed_curve_points_are_means_across_seeds_with_t_intervals(tmp_path: Path) -> None:
    from ontrack.viz.curves import plot_seed_curve

    rng = np.random.default_rng(3)
    groups, expected = [], []
    for alpha in (0.0, 0.1, 0.01):
        aux = {"type": "none"} if alpha == 0 else {"type": "offroad", "weights": {"alpha": alpha}}
        group, means = [], []
        for k in range(3):
            values = rng.uniform(0, 4, len(IDS))
            means.append(float(values.mean()))
            path = write_evaluation(
                tmp_path / f"a{alpha}-s{k}",
                IDS,
                {"offroad": values, "min_ade": np.ones(len(IDS))},
                settings={"run_config": {"aux": aux}},
            )
            group.append(load_evaluation(path))
        groups.append(group)
        expected.append((alpha, _t_interval(means)))
    fig = plot_seed_curve(groups, tmp_path / "curve.png", metrics=[("offroad", "Offroad")])
    assert (tmp_path / "curve.png").stat().st_size > 5_000
    ax = fig.axes[0]
    expected.sort()
    assert list(ax.lines[0].get_xdata()) == [a for a, _ in expected]
    assert list(ax.lines[0].get_ydata()) == pytest.approx([e[0] for _, e in expected])
    segments = ax.collections[0].get_segments()  # the error bars, in alpha order
    for (_, (_, low, high)), seg in zip(expected, segments, strict=True):
        assert (seg[0][1], seg[1][1]) == pytest.approx((low, high))


def test_readme_spec_example_loads(tmp_path: Path) -> None:
    import re

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    (block,) = re.findall(r"```yaml\n(.*?)```", readme, flags=re.S)
    spec = load_spec(_spec(tmp_path, block), out=tmp_path)
    assert [r.baseline for r in spec.runs] == [None, None, "autobots_ft"]
    assert spec.curve is not None and spec.attack == "all" and len(spec.checks) == 1


def test_attack_protocol_of_the_command_replaces_the_specs(tmp_path: Path) -> None:
    spec = load_spec(_spec(tmp_path, GOOD + "attack: all\nattack_protocol: paper\n"))
    assert spec.attack_protocol == "paper"
    spec = load_spec(_spec(tmp_path, GOOD + "attack: all\n"), attack_protocol="s-attack")
    assert spec.attack_protocol == "s-attack"
    with pytest.raises(SpecError, match=r"attack_protocol: applies to attacked scenes"):
        load_spec(_spec(tmp_path, GOOD), attack_protocol="paper")
