"""The quick start's figure shows what the quick start computes (`ontrack demo --figure`).

The numbers the figure annotates and carries as PNG metadata must equal `ontrack demo --json`
with the same arguments; the committed docs/quickstart_modes.png must equal the quick start as
it computes today (regenerate it with scripts/quickstart_figure.py when it does not).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

import ontrack.viz.quickstart as quickstart
from ontrack.cli import build_parser, main

FIGURE = Path(__file__).resolve().parents[2] / "docs" / "quickstart_modes.png"


def _demo_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, Any]:
    assert main(["demo", *args, "--json"]) == 0
    results: dict[str, Any] = json.loads(capsys.readouterr().out)
    return results


def _table_numbers(text: str) -> dict[str, tuple[str, str]]:
    rows = [line.split() for line in text.splitlines()[1:]]
    return {name: (before, after) for name, before, after in rows}


def test_figure_shows_the_demo_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("--scenes", "4", "--seed", "3", "--steps", "5")
    demo = _demo_json(capsys, *args)
    drawn: list[Any] = []
    save = quickstart.save_quick_start

    def keep(fig: Any, *rest: Any) -> None:
        drawn.append(fig)
        save(fig, *rest)

    monkeypatch.setattr(quickstart, "save_quick_start", keep)
    png = tmp_path / "demo.png"
    printed = _demo_json(capsys, *args, "--figure", str(png))
    for when in ("initial", "refined"):
        assert printed[when] == pytest.approx(demo[when], rel=1e-6, abs=1e-9)
    record = quickstart.read_quick_start_record(png)
    assert record == {"arguments": {"scenes": 4, "seed": 3, "steps": 5}, "results": printed}
    (fig,) = drawn
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    (table,) = [t for t in texts if t.startswith("metric")]
    shown = _table_numbers(table)
    assert set(shown) == set(demo["initial"])
    for name, (before, after) in shown.items():
        assert (before, after) == (f"{demo['initial'][name]:.3f}", f"{demo['refined'][name]:.3f}")
    assert main(["demo", *args, "--figure", str(png)]) == 2  # never overwritten
    assert "expected a new .png file" in capsys.readouterr().err


@pytest.mark.slow
def test_committed_figure_is_the_quick_start_of_today(capsys: pytest.CaptureFixture[str]) -> None:
    record = quickstart.read_quick_start_record(FIGURE)
    defaults = build_parser().parse_args(["demo"])
    arguments = {name: getattr(defaults, name) for name in ("scenes", "seed", "steps")}
    assert record["arguments"] == arguments, "docs/quickstart_modes.png: not the default demo"
    today = _demo_json(capsys)
    for when in ("initial", "refined"):
        assert set(record["results"][when]) == set(today[when])
        for name, value in today[when].items():
            # Half the last digit the figure prints: a change the figure would show fails.
            assert record["results"][when][name] == pytest.approx(value, abs=5e-4), (
                f"docs/quickstart_modes.png shows {when} {name} "
                f"{record['results'][when][name]:.3f}, the quick start computes {value:.3f}: "
                "run python scripts/quickstart_figure.py"
            )
