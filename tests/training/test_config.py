"""Configuration: composition from the package, presets, validation before training."""

from __future__ import annotations

from pathlib import Path

import pytest

from ontrack.cli import main
from ontrack.training.run import compose_config, prepare_run
from ontrack.training.settings import ConfigError


def test_default_config_composes_from_any_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = compose_config()
    assert cfg["model"]["name"] == "autobots" and cfg["data"]["dataset"] == "synthetic"
    assert cfg["trainer"]["accelerator"] == "cpu" and cfg["aux"]["type"] == "none"
    settings, resolved = prepare_run()
    assert settings.run_dir.parts[0] == "runs" and resolved["run_dir"] == str(settings.run_dir)
    again, _ = prepare_run()
    assert again.run_dir == settings.run_dir  # same config -> same run dir (auto-resume)
    other, _ = prepare_run(["seed=1"])
    assert other.run_dir != settings.run_dir


@pytest.mark.parametrize(
    ("model", "optim", "schedule"),
    [("autobots", "adam", "multistep"), ("wayformer", "adamw", "onecycle")],
)
def test_model_groups_bring_their_optimiser(model: str, optim: str, schedule: str) -> None:
    settings, _ = prepare_run([f"model={model}", "run_dir=x"])
    assert settings.model.name == model and settings.model.preset == "paper"
    assert settings.optim.name == optim and settings.optim.schedule == schedule
    assert settings.optim.clip == 5.0


def test_aux_types_select_their_terms_and_paper_presets() -> None:
    s, _ = prepare_run(["aux=offroad", "aux.weights.direction=3", "run_dir=x"])
    assert s.aux.weights.offroad > 0 and s.aux.weights.direction == 0  # not selected
    s, _ = prepare_run(["aux=all", "aux.preset=nuscenes/autobots", "run_dir=x"])
    w = s.aux.weights
    assert (w.original, w.alpha, w.offroad, w.direction, w.diversity) == (1, 1, 333, 100, 6)
    s, _ = prepare_run(["data=nuscenes_samples", "aux=offroad", "aux.preset=paper", "run_dir=x"])
    assert (s.aux.weights.original, s.aux.weights.offroad) == (0.01, 1)
    s, _ = prepare_run(["trainer.max_steps=7", "run_dir=x"])
    assert s.trainer.max_steps == 7 and s.trainer.max_epochs == -1


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["model=nonexistent"], "model"),
        (["model.name=nonexistent"], "model.name"),
        (["model.kwargs.bogus=1"], "model.kwargs.bogus"),
        (["aux=offroad", "aux.weights.offroad=-1"], "aux.weights.offroad"),
        (["aux.weights.alpha=-0.5"], "aux.weights.alpha"),
        (["aux=bogus"], "aux"),
        (["aux.type=bogus"], "aux.type"),
        (["aux=direction", "aux.weights.direction=0"], "aux.weights.direction"),
        (["aux=offroad", "aux.preset=synthetic/autobots"], "aux.preset"),
        (["unknown_key=1"], "unknown_key"),
        (["trainer.precision=16-mixed"], "trainer.precision"),
        (["trainer.devices=0"], "trainer.devices"),
        (["data=av2"], "data.source"),
        (["data.source=/does/not/exist"], "data.source"),
        (["data.sample.num_agents=0"], "data.sample.num_agents"),
        (["optim.lr=0"], "optim.lr"),
        (["resume=true"], "resume"),
        (["trainer.max_epochs=0"], "trainer.max_epochs"),
        (["finetune.checkpoint=/x.ckpt"], "finetune.checkpoint"),
        (["seed=-1"], "seed"),
        ([f"seed={2**32}"], "seed"),
    ],
)
def test_invalid_overrides_fail_before_training(
    overrides: list[str], key: str, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError) as info:
        prepare_run([*overrides, f"run_dir={tmp_path / 'run'}"])
    assert info.value.key == key
    assert str(info.value).startswith(f"{key}: ")


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["model=nonexistent"], "model"),
        (["aux=offroad", "aux.weights.offroad=-1"], "aux.weights.offroad"),
        (["aux.type=bogus"], "aux.type"),
        (["trainer.max_epochs=0"], "trainer.max_epochs"),
        (["trainer.max_steps=0"], "trainer.max_steps"),
    ],
)
def test_cli_exits_2_naming_the_key(
    overrides: list[str], key: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", *overrides, f"run_dir={tmp_path / 'run'}"]) == 2
    err = capsys.readouterr().err
    assert "configuration error" in err and key in err
    assert not (tmp_path / "run").exists()  # nothing was started


def test_finetune_missing_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["finetune", str(tmp_path / "missing.ckpt")]) == 2
    err = capsys.readouterr().err
    assert "finetune.checkpoint" in err and "does not exist" in err


def test_show_prints_resolved_config(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--show", "aux=diversity", "run_dir=x"]) == 0
    out = capsys.readouterr().out
    assert "type: diversity" in out and "max_diversity_distance: 20.0" in out


@pytest.mark.parametrize(
    ("overrides", "key", "expected"),
    [
        (["trainer.devices=two"], "trainer.devices", "could not be converted to Integer"),
        (["+trainer.bogus=1"], "trainer.bogus", "unknown key; known keys: accelerator, devices"),
        (["+data.sample.bogus=1"], "data.sample.bogus", "unknown key; known keys: history_steps"),
        (["data.sample.num_agents=many"], "data.sample.num_agents", "converted to Integer"),
        (["optim.milestones=[5,0]"], "optim.milestones", "expected an integer >= 1, got 0"),
        (["optim.gamma=2"], "optim.gamma", "expected a number in (0, 1], got 2.0"),
        (["optim.name=sgd"], "optim.name", "expected one of adam, adamw; got 'sgd'"),
        (["aux.margins.yaw=4"], "aux.margins.yaw", "expected a number in [0, pi], got 4.0"),
        (["aux.weights.offroad=nan"], "aux.weights.offroad", "expected a finite number"),
        (["eval.train_metrics=[min_ade,bogus]"], "eval.train_metrics", "got 'bogus'"),
        (["trainer.max_epochs=-1"], "trainer.max_epochs", "set max_epochs or max_steps"),
    ],
)
def test_schema_names_the_full_key(overrides: list[str], key: str, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        prepare_run([*overrides, "run_dir=x"])
    assert info.value.key == key and expected in str(info.value)


def test_parse_settings_checks_plain_configs_too() -> None:
    """A configuration read back from a checkpoint is held to the same schema."""
    from ontrack.training.schema import parse_settings

    cfg = compose_config(["run_dir=x"])
    assert parse_settings(cfg).trainer.devices == 1
    with pytest.raises(ConfigError, match=r"^trainer\.devices: Value 'two'"):
        parse_settings({**cfg, "trainer": {**cfg["trainer"], "devices": "two"}})
    with pytest.raises(ConfigError, match=r"^model\.bogus: unknown key; known keys: name, "):
        parse_settings({**cfg, "model": {**cfg["model"], "bogus": 1}})
    sparse = parse_settings({"run_dir": "x", "trainer": {"max_steps": 3}})  # the rest: defaults
    assert sparse.trainer.max_steps == 3 and sparse.optim.milestones == (10, 20, 30, 40, 50)


def test_diversity_gate_defaults_to_the_barrier_and_is_checked() -> None:
    settings, _ = prepare_run(["aux=diversity", "run_dir=x"])
    assert settings.aux.diversity_gate == "barrier"
    settings, _ = prepare_run(["aux=diversity", "aux.diversity_gate=indicator", "run_dir=x"])
    assert settings.aux.diversity_gate == "indicator"
    with pytest.raises(ConfigError, match=r"aux\.diversity_gate"):
        prepare_run(["aux=diversity", "aux.diversity_gate=soft", "run_dir=x"])


def test_config_errors_survive_a_process_boundary() -> None:
    """A study's pool worker re-raises its ConfigError in the parent (pickled), key intact."""
    import pickle

    from ontrack.training.rundir import RunDirError

    for error in (ConfigError("trainer.max_steps", "0 trains nothing"), RunDirError("x", "y")):
        copy = pickle.loads(pickle.dumps(error))
        assert type(copy) is type(error)
        assert (copy.key, str(copy)) == (error.key, str(error))


def test_best_checkpoint_follows_the_monitored_metrics_direction(tmp_path: Path) -> None:
    """best.ckpt keeps the largest diversity or coverage and the smallest error or loss."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    from ontrack.metrics import metric_spec
    from ontrack.training.trainer import build_trainer

    for monitor, mode in [
        ("val/diversity", "max"),
        ("val/maneuver_coverage", "max"),
        ("val/min_ade", "min"),
        ("val/offroad", "min"),
        ("val/loss", "min"),
    ]:
        settings, _ = prepare_run([f"eval.monitor={monitor}", f"run_dir={tmp_path / 'run'}"])
        callbacks = build_trainer(settings, logger=False).checkpoint_callbacks
        (best,) = [c for c in callbacks if isinstance(c, ModelCheckpoint) and c.monitor]
        assert best.monitor == monitor and best.mode == mode, monitor
        name = monitor.removeprefix("val/")
        if name not in ("loss", "maneuver_coverage"):
            assert metric_spec(name).higher_is_better is (mode == "max")
