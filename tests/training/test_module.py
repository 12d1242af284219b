"""The LightningModule: objective per aux type, metrics, optimisers, coverage."""

from __future__ import annotations

import math

import pytest
import torch

from ontrack.data.synthetic.batch import make_synthetic_batch
from ontrack.losses import LossWeights
from ontrack.models import build_model
from ontrack.training import (
    AuxSettings,
    ManeuverCoverage,
    OptimSettings,
    TrajectoryLightningModule,
    maneuver_hits,
)

WEIGHTS = {
    "none": LossWeights(),
    "offroad": LossWeights(0.5, 2.0, offroad=1.0),
    "direction": LossWeights(0.5, 2.0, direction=1.0),
    "diversity": LossWeights(1.0, 0.1, diversity=1.0),
    "all": LossWeights(1.0, 0.5, 1.0, 0.5, 0.1),
}


@pytest.mark.parametrize("kind", list(WEIGHTS))
def test_objective_and_backward_for_each_aux_type(kind: str) -> None:
    torch.manual_seed(0)
    model = build_model("autobots", preset="tiny", future_steps=30)
    module = TrajectoryLightningModule(model, AuxSettings(type=kind, weights=WEIGHTS[kind]))  # type: ignore[arg-type]
    batch = make_synthetic_batch(4, seed=1)
    output = module(batch)
    total, aux, parts = module.objective(batch, output)
    w = WEIGHTS[kind]
    original = parts["model_loss"]
    expected = w.original * original + w.alpha * (
        w.offroad * aux.offroad + w.direction * aux.direction - w.diversity * aux.diversity
    )
    torch.testing.assert_close(total.detach(), expected.detach())
    for name in ("offroad", "direction", "diversity"):
        value = float(getattr(aux, name).detach())
        if name == "offroad" and w.diversity > 0:
            assert math.isfinite(value)  # computed as diversity's feasibility gate
        elif getattr(w, name) > 0:
            assert math.isfinite(value)
            if name == "direction":  # offroad / diversity may be 0 for an untrained model
                assert value > 0
        else:
            assert value == 0.0
    total.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_aux_changes_gradients_of_all_modes() -> None:
    torch.manual_seed(0)
    model = build_model("autobots", preset="tiny", future_steps=30)
    w = LossWeights(0.0, 1.0, direction=1.0)
    module = TrajectoryLightningModule(model, AuxSettings(type="direction", weights=w))
    batch = make_synthetic_batch(2, seed=2)
    output = module(batch)
    output.trajectories.retain_grad()
    total, _, _ = module.objective(batch, output)
    total.backward()
    assert output.trajectories.grad is not None
    per_mode = output.trajectories.grad.abs().sum(dim=(0, 2, 3))
    assert bool((per_mode > 0).all()), "every mode gets a gradient from the aux loss"


def test_a_pedestrian_target_adds_no_auxiliary_term() -> None:
    """Map terms describe vehicles: a pedestrian's modes get no auxiliary gradient, the
    offroad term is the mean over the vehicles' modes only, and validation leaves the
    pedestrian out of the map metrics."""
    from dataclasses import replace

    from ontrack.data.scene import OBJECT_TYPES
    from ontrack.losses.offroad import offroad_per_mode

    torch.manual_seed(0)
    model = build_model("autobots", preset="tiny", future_steps=30)
    module = TrajectoryLightningModule(model, AuxSettings(type="all", weights=WEIGHTS["all"]))
    batch = make_synthetic_batch(3, seed=4)
    kinds = batch.agent_type.clone()
    kinds[1, 0] = OBJECT_TYPES.index("PEDESTRIAN")
    mixed = replace(batch, agent_type=kinds)
    with torch.no_grad():
        output = module(mixed)
    # pull the modes far off the road so that every term has something to say
    pred = (output.trajectories + torch.tensor([0.0, 30.0])).requires_grad_(True)
    _, aux, _ = module.objective(mixed, replace(output, trajectories=pred))
    (aux.offroad + aux.direction - aux.diversity).backward()  # the model's own loss left out
    assert pred.grad is not None
    assert float(pred.grad[1].abs().sum()) == 0.0
    assert float(pred.grad[0].abs().sum()) > 0 and float(pred.grad[2].abs().sum()) > 0
    per_mode, mode_valid = offroad_per_mode(
        pred.detach(), batch.area, module.aux_settings.margins.offroad_margin
    )
    vehicles = torch.tensor([True, False, True])
    expected = per_mode[vehicles][mode_valid[vehicles]].mean()
    assert float(per_mode[1].sum()) > 0  # the pedestrian would have counted
    torch.testing.assert_close(aux.offroad.detach(), expected)

    module.val_metrics.update(**module._metric_inputs(mixed, replace(output, trajectories=pred)))
    counts = dict(zip(module.val_metrics.names, module.val_metrics.count.tolist(), strict=True))
    module.val_metrics.reset()
    assert counts["min_ade"] == 3
    assert counts["offroad"] == counts["direction"] == counts["diversity"] == 2


def test_validation_metrics_cover_every_metric() -> None:
    from ontrack.metrics import METRICS

    model = build_model("autobots", preset="tiny", future_steps=30)
    module = TrajectoryLightningModule(model)
    batch = make_synthetic_batch(3, seed=3)
    with torch.no_grad():
        out = module(batch)
    module.val_metrics.update(**module._metric_inputs(batch, out))
    module.val_coverage.update(out.trajectories, batch.extras or [{}] * 3)
    results = module.validation_results()
    assert set(METRICS) <= set(results)
    assert all(math.isfinite(v) for v in results.values())
    assert "maneuver_coverage" not in results  # no synthetic endpoints in these batches


def test_optimisers() -> None:
    model = build_model("autobots", preset="tiny")
    module = TrajectoryLightningModule(model, optim=OptimSettings(milestones=(2, 4), gamma=0.5))
    conf = module.configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    assert isinstance(opt, torch.optim.Adam) and opt.param_groups[0]["lr"] == pytest.approx(7.5e-4)
    lrs = []
    for _ in range(5):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == pytest.approx([7.5e-4, 7.5e-4, 3.75e-4, 3.75e-4, 1.875e-4])
    const = TrajectoryLightningModule(
        model, optim=OptimSettings(name="adamw", lr=1e-3, schedule="constant", weight_decay=0.1)
    ).configure_optimizers()
    assert isinstance(const, torch.optim.AdamW) and const.param_groups[0]["weight_decay"] == 0.1


def test_maneuver_coverage() -> None:
    final = torch.tensor([[10.0, 0.0], [0.0, 10.0]])
    ends = torch.tensor([[11.0, 0.5], [0.0, -10.0], [0.0, 13.5]])
    assert maneuver_hits(final, ends, 4.0).tolist() == [True, False, True]
    metric = ManeuverCoverage(threshold=4.0)
    pred = torch.zeros(2, 2, 5, 2)
    pred[:, :, -1] = final
    metric.update(pred, [{"maneuver_endpoints": ends.numpy()}, {"maneuver_endpoints": [[10, 1]]}])
    out = metric.compute()
    assert float(out["maneuver_coverage"]) == pytest.approx(3 / 4)
    assert float(out["maneuver_coverage_multi"]) == pytest.approx(2 / 3)
    assert int(out["maneuvers"]) == 4
    metric.update(pred[:1], [{}])  # real data: no endpoints, not counted
    assert metric.counts()["maneuver_coverage"] == 4
    with pytest.raises(ValueError, match="threshold"):
        ManeuverCoverage(threshold=0)
