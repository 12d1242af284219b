"""Fine-tuning: model weights from a checkpoint, fresh optimiser / schedule / step counter."""

from __future__ import annotations

from pathlib import Path

import torch
from lightning.pytorch.callbacks import Callback

from ontrack.models import build_model
from ontrack.training import TrajectoryLightningModule, load_model_weights
from ontrack.training.run import prepare_run, train

from .conftest import TINY


class _Capture(Callback):
    def __init__(self) -> None:
        self.first_step: int | None = None
        self.start_weights: dict[str, torch.Tensor] = {}

    def on_train_start(self, trainer: object, pl_module: TrajectoryLightningModule) -> None:  # type: ignore[override]
        self.start_weights = {k: v.clone() for k, v in pl_module.model.state_dict().items()}

    def on_train_batch_start(self, trainer: object, *args: object) -> None:  # type: ignore[override]
        if self.first_step is None:
            self.first_step = int(trainer.global_step)  # type: ignore[attr-defined]


def test_finetune_loads_weights_and_resets_optimiser(base_checkpoint: Path, tmp_path: Path) -> None:
    base = torch.load(base_checkpoint, map_location="cpu", weights_only=False)
    assert base["global_step"] == 4
    # The model config comes from the checkpoint: no model override given here.
    settings, cfg = prepare_run(
        [
            *[o for o in TINY if not o.startswith("model=")],
            "aux=diversity",
            "finetune.max_steps=2",
            "finetune.lr=1e-4",
            f"run_dir={tmp_path / 'ft'}",
        ],
        finetune_from=base_checkpoint,
    )
    assert settings.model.name == "autobots" and settings.model.preset == "tiny"
    assert settings.optim.lr == 1e-4 and settings.optim.schedule == "constant"
    assert settings.trainer.max_steps == 2
    capture = _Capture()
    result = train(settings, cfg, callbacks=[capture], print_summary=False)
    base_weights = {k.removeprefix("model."): v for k, v in base["state_dict"].items()}
    for name, value in capture.start_weights.items():
        torch.testing.assert_close(value, base_weights[name], msg=name)
    assert capture.first_step == 0 and result.global_step == 2
    ft = torch.load(settings.last_checkpoint, map_location="cpu", weights_only=False)
    assert ft["global_step"] == 2
    (state,) = ft["optimizer_states"]
    assert state["param_groups"][0]["lr"] == 1e-4
    steps = {int(s["step"]) for s in state["state"].values()}
    assert steps == {2}, "a fresh Adam state: 2 steps, not 4 + 2"
    assert ft["lr_schedulers"] == []
    assert ft["hyper_parameters"]["finetune"]["checkpoint"] == str(base_checkpoint.resolve())


def test_load_model_weights_rejects_another_architecture(base_checkpoint: Path) -> None:
    import pytest

    model = build_model("autobots", preset="tiny")
    hp = load_model_weights(model, base_checkpoint)
    assert hp["model"]["name"] == "autobots"
    with pytest.raises(ValueError, match="does not fit"):
        load_model_weights(build_model("wayformer", preset="tiny"), base_checkpoint)
