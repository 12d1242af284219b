"""Make docs/quickstart_modes.png again: the quick start's figure (``ontrack demo --figure``).

    python scripts/quickstart_figure.py [--out docs/quickstart_modes.png]

Runs the quick start with its default arguments, draws it into a new file next to OUT and
moves that file over OUT: the one deliberate overwrite, since the figure must follow what the
quick start computes (tests/cli/test_demo_figure.py fails when it no longer does). A lock next
to OUT keeps two runs from writing it at once.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ontrack.cli import main as ontrack
from ontrack.io import OutputLock

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "quickstart_modes.png"


def regenerate(out: Path) -> int:
    """Draw the quick start into ``out`` (replacing it); returns the demo's exit status."""
    lock = OutputLock.acquire(out.with_name(f".{out.name}.lock"), f"the figure {out}")
    new = out.with_name(f".{out.stem}.{os.getpid()}{out.suffix}")
    try:
        code = ontrack(["demo", "--figure", str(new)])
        if code == 0:
            os.replace(new, out)
            print(f"{out} made again from the quick start")
        return code
    finally:
        new.unlink(missing_ok=True)
        lock.release(remove=True)


def main(argv: list[str] | None = None) -> int:
    """Parse ``--out`` and regenerate the figure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the PNG to replace")
    return regenerate(parser.parse_args(argv).out)


if __name__ == "__main__":
    sys.exit(main())
