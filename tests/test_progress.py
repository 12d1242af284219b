"""The one progress bar: what it shows, and that a hidden bar shows nothing."""

from __future__ import annotations

import time

import pytest

from ontrack.progress import format_rate, progress_bar, track


def test_rate_only_when_meaningful() -> None:
    assert format_rate(None, 5, "file") == ""
    assert format_rate(0.0, 5, "file") == ""
    assert format_rate(1000.0, 1, "batch") == ""  # one batch says nothing about a rate
    assert format_rate(12.34, 2, "file") == "12.3 file/s"
    assert format_rate(250.4, 9, "sample") == "250 sample/s"
    assert format_rate(0.25, 3, "file") == "4.0 s/file"  # slow items: seconds per item


def test_shown_bar_writes_its_final_state(capsys: pytest.CaptureFixture[str]) -> None:
    seen = []
    for item in track(["a", "b", "c"], "reading x", unit="file", show=True):
        time.sleep(0.05)
        seen.append(item)
    assert seen == ["a", "b", "c"]
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("reading x") and "3/3" in line and "0:00:00" in line
    assert "file/s" in line and "it/s" not in line

    with progress_bar("scoring", 1, unit="batch", show=True) as bar:
        bar.advance(note="7 samples")
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "1/1" in line and "7 samples" in line and "/s" not in line


def test_hidden_bar_writes_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    with progress_bar("reading", 3, show=False) as bar:
        bar.advance(3, note="n")
    assert list(track(range(4), "x", show=None)) == [0, 1, 2, 3]  # stderr is no terminal here
    assert capsys.readouterr().err == ""
