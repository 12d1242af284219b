"""The command line on the base install: everything but ``train`` / ``finetune`` works without
the ``train`` extra, and those two say how to get it.

The base install is simulated in a subprocess by making ``lightning``, ``hydra`` and
``omegaconf`` unimportable (``sys.modules[name] = None``, which is what a missing package looks
like to ``import`` and :func:`importlib.util.find_spec`); CI also runs the commands in a real
second virtual environment without extras (``.ci/run``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

_BLOCKED = ("lightning", "lightning_fabric", "pytorch_lightning", "hydra", "omegaconf")

_DRIVER = """
import contextlib, io, json, sys
for name in {blocked!r}:
    sys.modules[name] = None
from ontrack.cli import main
results = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    results.append({{"argv": argv, "code": code, "out": out.getvalue(), "err": err.getvalue()}})
loaded = sorted(m for m in {blocked!r} if sys.modules.get(m) is not None)
print(json.dumps({{"results": results, "loaded": loaded}}))
"""


def _run_without_train_extra(commands: list[list[str]]) -> list[dict[str, object]]:
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER.format(blocked=_BLOCKED), json.dumps(commands)],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    payload = json.loads(proc.stdout.strip().splitlines()[-1])
    assert payload["loaded"] == []
    results: list[dict[str, object]] = payload["results"]
    return results


def test_parser_imports_nothing_heavy() -> None:
    code = (
        "import sys; from ontrack.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('torch', 'lightning', 'hydra', 'numba', 'matplotlib') "
        "if m in sys.modules))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert proc.stdout.strip() == "[]"


def test_commands_without_the_train_extra(sample_data: Path) -> None:
    sample = next(iter(sorted((sample_data / "nuscenes-prediction-samples").glob("*/sd_*.pkl"))))
    help_, demo, inspect, train, finetune, bench = _run_without_train_extra(
        [
            ["--help"],
            ["demo", "--scenes", "2", "--steps", "2", "--json"],
            ["data", "inspect", str(sample), "--json"],
            ["train", "trainer.max_steps=1"],
            ["finetune", "missing.ckpt"],
            ["bench", "--help"],
        ]
    )
    assert help_["code"] == 0 and "demo" in str(help_["out"]) and "::" not in str(help_["out"])
    assert demo["code"] == 0, demo["err"]
    assert set(json.loads(str(demo["out"]))) >= {"initial", "refined"}
    assert inspect["code"] == 0, inspect["err"]
    assert json.loads(str(inspect["out"]))["windows"] >= 1
    for result, name in ((train, "train"), (finetune, "finetune")):
        assert result["code"] == 2
        lines = str(result["err"]).strip().splitlines()
        assert len(lines) == 1
        assert lines[0].startswith(f"ontrack {name}: ")
        assert 'pip install "ontrack[train]"' in lines[0] and "lightning" in lines[0]
    assert bench["code"] == 0
    assert "losses" in str(bench["out"]) and "models" in str(bench["out"])
