"""Command line: the quick start and the benchmark run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ontrack.bench.losses import main as bench_main
from ontrack.cli import main


def test_demo_refinement_reduces_offroad(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--scenes", "6", "--steps", "15", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert results["refined"]["offroad"] < results["initial"]["offroad"]
    assert results["refined"]["direction"] < results["initial"]["direction"]


def test_loss_benchmark_smoke(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    code = bench_main(
        ["--data", str(sample_data), "--sizes", "1", "--repeats", "1", "--out", str(out)]
    )
    assert code == 0
    rows = json.loads(out.read_text())
    losses = {r["loss"] for r in rows}
    assert {
        "offroad",
        "direction",
        "diversity",
        "all three",
        "offroad all-pairs",
        "offroad ring-padded",
    } <= losses
    assert {r["case"] for r in rows} == {"200 m box", "whole map"}
    assert "x faster" in capsys.readouterr().out


def test_offroad_formulations_agree(sample_data: Path) -> None:
    """Our culled search, the all-pairs broadcast and the ring-padded broadcast give one value."""
    import torch

    from ontrack.bench.loss_cases import (
        all_pairs_offroad,
        build_cases,
        load_nuscenes_samples,
        ring_padded_offroad,
    )
    from ontrack.losses import offroad_loss

    torch.manual_seed(0)
    boxed, whole = build_cases(load_nuscenes_samples(sample_data), 4)
    for case in (boxed, whole):
        pred = case.pred + torch.randn_like(case.pred).cumsum(2) * 0.5
        ours = offroad_loss(pred, case.area, reduction="mean")
        assert ours > 0
        torch.testing.assert_close(ours, all_pairs_offroad(pred, case.area), rtol=1e-5, atol=1e-4)
        if case is boxed:  # the padded layout of the whole map would need ~40 GB
            padded = ring_padded_offroad(pred, case.rings, case.ring_mask)
            torch.testing.assert_close(ours, padded, rtol=1e-5, atol=1e-4)
