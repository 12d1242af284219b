from __future__ import annotations

import pytest
import torch

from ontrack.models import (
    MODELS,
    PRESETS,
    AutoBotsEgo,
    ModelOutput,
    TrajectoryModel,
    Wayformer,
    build_model,
)


def _output(b: int = 2, m: int = 3, t: int = 4) -> ModelOutput:
    logits = torch.randn(b, m)
    return ModelOutput(
        trajectories=torch.randn(b, m, t, 2, requires_grad=True),
        scale=torch.rand(b, m, t, 2) + 0.1,
        correlation=torch.zeros(b, m, t),
        logits=logits,
        probabilities=logits.softmax(-1),
    )


def test_output_properties_detach_and_to() -> None:
    out = _output()
    assert (out.num_modes, out.future_steps) == (3, 4)
    assert not out.detach().trajectories.requires_grad
    assert out.to(dtype=torch.float64).scale.dtype == torch.float64


def test_registry_builds_known_models() -> None:
    assert set(MODELS) == {"autobots", "wayformer"}
    assert isinstance(build_model("autobots", "tiny"), AutoBotsEgo)
    assert isinstance(build_model("WayFormer", "tiny"), Wayformer)
    for name in MODELS:
        assert set(PRESETS[name]) == {"paper", "tiny"}


def test_registry_unknown_name_lists_known() -> None:
    with pytest.raises(ValueError, match=r"unknown model 'mtr'; known models: autobots, wayformer"):
        build_model("mtr")


def test_registry_unknown_preset_lists_known() -> None:
    with pytest.raises(ValueError, match=r"known presets: paper, tiny"):
        build_model("autobots", preset="huge")


def test_registry_unknown_keyword_is_a_type_error() -> None:
    with pytest.raises(TypeError):
        build_model("autobots", d_modle=3)


def test_overrides_beat_preset() -> None:
    model = build_model("wayformer", "tiny", d_model=16, num_modes=4, future_steps=7)
    assert (model.num_modes, model.future_steps) == (4, 7)
    assert isinstance(model, Wayformer) and model.d_model == 16


def test_paper_defaults() -> None:
    autobots = build_model("autobots")
    assert isinstance(autobots, AutoBotsEgo)
    assert autobots.d_model == 128 and (autobots.num_modes, autobots.future_steps) == (6, 60)
    assert len(autobots.temporal_layers) == 2 and len(autobots.decoder_layers) == 2
    assert autobots.temporal_layers[0].self_block.attention.num_heads == 16
    assert autobots.temporal_layers[0].ff.net[0].out_features == 384
    wayformer = build_model("wayformer")
    assert isinstance(wayformer, Wayformer)
    assert wayformer.d_model == 256 and wayformer.latents.shape == (192, 256)
    assert len(wayformer.encoder) == 2 and len(wayformer.decoder) == 8
    assert wayformer.decoder[0].self_block.attention.num_heads == 4
    assert wayformer.decoder[0].ff.net[0].out_features == 1024


@pytest.mark.parametrize(("modes", "steps"), [(0, 10), (6, 0)])
def test_bad_sizes(modes: int, steps: int) -> None:
    with pytest.raises(ValueError, match="must be >= 1"):
        AutoBotsEgo(num_modes=modes, future_steps=steps)


def test_heads_must_divide_width() -> None:
    with pytest.raises(ValueError, match="must divide d_model"):
        Wayformer(d_model=30, num_heads=4)


def test_base_class_is_abstract() -> None:
    with pytest.raises(TypeError):
        TrajectoryModel(1, 1)  # type: ignore[abstract]
