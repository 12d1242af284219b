"""``ontrack evaluate`` on the command line: table, JSON, and errors with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ontrack.cli import main
from tests.prediction_writers import constant_velocity, write_av2


def test_evaluate_predictions_prints_table_and_json(
    sample_data: Path, nuscenes_export: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    export = pq.read_table(nuscenes_export).slice(0, 3)
    path = write_av2(export, constant_velocity(export), tmp_path / "p.parquet")
    data = str(sample_data / "nuscenes-prediction-samples")
    args = ["evaluate", "--predictions", str(path), "--data", data, "--limit", "3"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "3 of 3 samples scored" in out and "min_ade" in out and "95% interval" in out
    assert main([*args, "--out", str(tmp_path / "b"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["predictions_matched"] == 3
    assert summary == json.loads((tmp_path / "b" / "summary.json").read_text())
    # the same directory again: refused, nothing overwritten
    assert main([*args, "--out", str(tmp_path / "b")]) == 2
    assert "already exists" in capsys.readouterr().err


def test_evaluate_needs_exactly_one_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["evaluate", "--data", "synthetic:2:0", "--out", str(tmp_path / "x")]) == 2
    assert "give either a checkpoint" in capsys.readouterr().err
    missing = tmp_path / "missing.parquet"
    code = main(
        ["evaluate", "--predictions", str(missing), "--data", "synthetic:2:0", "--out",
         str(tmp_path / "y")]
    )  # fmt: skip
    assert code == 2
    assert f"{missing}: prediction file not found" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--devices", "0"], "--devices must be at least 1, got 0"),
        (["--num-nodes", "-1"], "--num-nodes must be at least 1, got -1"),
        (["--workers", "-2"], "--workers must be 0 or more, got -2"),
        (["--limit", "0"], "--limit must be at least 1, got 0"),
    ],
)
def test_bad_counts_are_one_line_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    ckpt = tmp_path / "never-read.ckpt"
    out = tmp_path / "out"
    assert main(["evaluate", str(ckpt), "--data", "synthetic:2:0", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"ontrack evaluate: error: {message}"
    assert not out.exists()


def test_unknown_device_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["evaluate", "x.ckpt", "--data", "synthetic:2:0", "--out", str(tmp_path), "--device",
              "tpu"])  # fmt: skip
    assert stop.value.code == 2
    assert "--device: invalid choice: 'tpu'" in capsys.readouterr().err


def test_out_that_cannot_be_created_fails_before_reading(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("user data")
    preds = tmp_path / "p.json"
    preds.write_text("[]")
    data = str(sample_data / "nuscenes-prediction-samples")
    for out in (blocker, blocker / "eval"):
        code = main(["evaluate", "--predictions", str(preds), "--data", data, "--out", str(out)])
        assert code == 2
        err = capsys.readouterr().err
        assert str(out) in err and len(err.strip().splitlines()) == 1, err
    assert blocker.read_text() == "user data"


def test_attack_protocol_choices_are_the_protocols(capsys: pytest.CaptureFixture[str]) -> None:
    from ontrack.attack import AttackProtocol
    from ontrack.cli.attack import ATTACK_PROTOCOLS

    assert tuple(protocol.value for protocol in AttackProtocol) == ATTACK_PROTOCOLS
    for command in (["evaluate"], ["attack", "export"]):
        with pytest.raises(SystemExit) as exited:
            main([*command, "--attack-protocol", "nonsense"])
        assert exited.value.code == 2
        assert "'faithful', 'paper', 's-attack'" in capsys.readouterr().err
