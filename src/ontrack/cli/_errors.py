"""The one-line error every command handler prints for bad input."""

from __future__ import annotations

import sys

__all__ = ["usage_error"]


def usage_error(command: str, exc: BaseException | str) -> int:
    """Print ``ontrack COMMAND: error: MESSAGE`` on standard error; return exit status 2."""
    print(f"ontrack {command}: error: {exc}", file=sys.stderr)
    return 2
