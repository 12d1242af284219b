"""The metric registry: every list of metrics is a view of it, and its records say the truth."""

from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

import ontrack.metrics as metrics
from ontrack.bench.loss_cases import Case, build_cases, load_nuscenes_samples
from ontrack.metrics import (
    DEFAULT_METRIC_CONFIG,
    MAP_METRICS,
    METRIC_REGISTRY,
    METRICS,
    PAPER_METRICS,
    PER_MODE_METRICS,
    MetricConfig,
    TrajectoryMetrics,
    compute_metrics,
    metric_spec,
    miss_rate,
)

BATCH = 8


@pytest.fixture(scope="module")
def real_case(sample_data: Path) -> tuple[Case, torch.Tensor]:
    """Random walks around eight nuScenes targets' recorded futures, with those futures."""
    scenes = load_nuscenes_samples(sample_data)
    case = build_cases(scenes, BATCH)[0]
    futures = []
    for i in range(BATCH):
        scene = scenes[i % len(scenes)]
        now = scene.current_index if scene.current_index is not None else 0
        futures.append(scene.tracks.position[int(scene.target_indices[0])][now + 1 : now + 61])
    return case, torch.as_tensor(np.stack(futures), dtype=case.pred.dtype)


def _inputs(case: Case, gt: torch.Tensor) -> dict[str, object]:
    prob = torch.full(case.pred.shape[:2], 1.0 / case.pred.shape[1])
    return dict(gt=gt, prob=prob, area=case.area, centerlines=case.centerlines, start=case.start)


def test_the_lists_of_metrics_are_views_of_the_registry() -> None:
    specs = list(METRIC_REGISTRY.values())
    assert [s.name for s in specs] == list(METRIC_REGISTRY) == list(METRICS)
    assert all(METRICS[s.name] is s.function for s in specs)
    assert tuple(s.name for s in specs if s.needs_map) == MAP_METRICS
    assert tuple(s.name for s in specs if s.in_paper_table) == PAPER_METRICS
    assert dict(PER_MODE_METRICS) == {s.name: s.per_mode for s in specs if s.per_mode}
    assert len({s.label for s in specs}) == len(specs)  # report columns are told apart
    with pytest.raises(TypeError):
        METRICS["mine"] = METRICS["min_ade"]  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        metric_spec("offroad").label = "x"  # type: ignore[misc]
    with pytest.raises(ValueError, match=r"unknown name 'minade'.*min_ade"):
        metric_spec("minade")


def test_needs_map_is_exactly_what_map_valid_turns_off(
    real_case: tuple[Case, torch.Tensor],
) -> None:
    case, gt = real_case
    off = torch.zeros(BATCH, dtype=torch.bool)
    results = compute_metrics(list(METRICS), case.pred, **_inputs(case, gt), map_valid=off)
    everyone = compute_metrics(list(METRICS), case.pred, **_inputs(case, gt))
    for name, spec in METRIC_REGISTRY.items():
        assert bool(everyone[name].valid.any()), name
        assert bool(results[name].valid.any()) == (not spec.needs_map), name


def test_the_direction_of_each_metric(real_case: tuple[Case, torch.Tensor]) -> None:
    """Modes twice as far from the recorded future: every accuracy metric grows, and those are
    worse predictions (lower is better); the modes are also twice as far apart, so diversity
    grows, and more diverse modes are what the diversity term asks for (higher is better)."""
    case, gt = real_case
    walk = case.pred - gt.unsqueeze(1)
    inputs = _inputs(case, gt) | {"area": None}  # diversity ungated: the spread alone counts
    names = ["min_ade", "min_fde", "brier_min_fde", "diversity"]
    near = compute_metrics(names, gt.unsqueeze(1) + walk, **inputs)
    far = compute_metrics(names, gt.unsqueeze(1) + 2 * walk, **inputs)
    for name in names:
        assert float(far[name].value.mean()) > float(near[name].value.mean()), name
        assert metric_spec(name).higher_is_better is (name == "diversity")
    assert [n for n, s in METRIC_REGISTRY.items() if s.higher_is_better] == ["diversity"]


def test_metric_classes_follow_the_registry() -> None:
    for exported in ("MinADE", "MinFDE", "MissRate", "Offroad", "Diversity", "OffroadModeRate"):
        cls = getattr(metrics, exported)
        instance = cls()
        (name,) = instance.names
        assert cls.__name__ == exported
        assert cls.higher_is_better is metric_spec(name).higher_is_better
        assert metric_spec(name).unit in (cls.__doc__ or "")
        assert type(pickle.loads(pickle.dumps(instance))) is cls


def test_metric_config_is_the_metrics_keywords(real_case: tuple[Case, torch.Tensor]) -> None:
    case, gt = real_case
    assert DEFAULT_METRIC_CONFIG.miss_threshold == metrics.DEFAULT_MISS_THRESHOLD_M
    for threshold in (0.5, 2.0, 8.0):
        config = MetricConfig(miss_threshold=threshold)
        expected = miss_rate(case.pred, gt, threshold)
        got = compute_metrics(["miss_rate"], case.pred, gt=gt, **config.options())
        assert torch.equal(got["miss_rate"].value, expected)
        aggregated = TrajectoryMetrics(["miss_rate"], **config.options())
        aggregated.update(case.pred, gt=gt)
        assert float(aggregated.compute()["miss_rate"]) == pytest.approx(float(expected.mean()))
    loose = MetricConfig(dataclasses.replace(DEFAULT_METRIC_CONFIG.margins, offroad_margin=3.0))
    strict = compute_metrics(["offroad"], case.pred, area=case.area)["offroad"].value
    wide = compute_metrics(["offroad"], case.pred, area=case.area, **loose.options())
    assert bool((wide["offroad"].value >= strict).all()) and bool(
        (wide["offroad"].value > strict).any()
    )
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="miss_threshold"):
            MetricConfig(miss_threshold=bad)
