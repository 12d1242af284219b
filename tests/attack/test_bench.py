"""The attack benchmark runs end to end on real samples and prints its figures."""

from __future__ import annotations

from pathlib import Path

import pytest

from ontrack.bench.__main__ import main as bench_main


def test_attack_benchmark_smoke(sample_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = bench_main(["attack", "--data", str(sample_data), "--batch-size", "4", "--repeats", "1"])
    out = capsys.readouterr().out
    assert code == 0
    assert "attack numba (18 variants)" in out and "forward (AutoBots tiny)" in out
    assert "attack (numba, all 18 variants) / one forward pass:" in out
