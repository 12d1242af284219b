"""``python -m ontrack.cli ARGS``: the same as the ``ontrack ARGS`` command."""

from __future__ import annotations

import sys

from ontrack.cli import main

if __name__ == "__main__":
    sys.exit(main())
