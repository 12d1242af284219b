"""`ontrack train -h` lists the configuration groups the package ships, without torch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import ontrack.training.conf

_DRIVER = """
import contextlib, io, sys
from ontrack.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        main(["train", "-h"])
    except SystemExit:
        pass
heavy = sorted(m for m in ("torch", "lightning", "hydra", "omegaconf") if m in sys.modules)
print(out.getvalue())
print("heavy:", heavy)
"""


def test_train_help_lists_every_packaged_group_option() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER], capture_output=True, text=True, check=True, timeout=120
    )
    text = proc.stdout
    assert text.rstrip().endswith("heavy: []")
    conf = Path(ontrack.training.conf.__file__).parent
    groups = {
        d.name: sorted(f.stem for f in d.glob("*.yaml")) for d in conf.iterdir() if d.is_dir()
    }
    assert {"model", "data", "aux", "trainer"} <= set(groups)
    listed = {}
    for line in text.split("groups:", 1)[1].splitlines():
        name, _, options = line.strip().partition("=")
        if options.startswith("{"):
            listed[name] = options.strip("{}").split(",")
    assert listed == groups
