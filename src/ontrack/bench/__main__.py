"""``python -m ontrack.bench NAME [options]``.

Names: ``losses``, ``attack``, ``attack-fidelity``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch to a benchmark by name."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name == "losses":
        from ontrack.bench.losses import main as losses_main

        return losses_main(rest)
    if name == "attack":
        from ontrack.bench.attack import main as attack_main

        return attack_main(rest)
    if name == "attack-fidelity":
        from ontrack.bench.attack_fidelity import main as fidelity_main

        return fidelity_main(rest)
    print(f"unknown benchmark {name!r}; known: losses, attack, attack-fidelity", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
