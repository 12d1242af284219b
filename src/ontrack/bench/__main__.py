"""``python -m ontrack.bench NAME [options]``: the same as ``ontrack bench NAME [options]``."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``NAME [options]`` like ``ontrack bench`` and run the benchmark."""
    from ontrack.cli import main as cli_main

    return cli_main(["bench", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
