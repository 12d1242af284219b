"""``python -m ontrack.cli``: the ``ontrack`` command."""

import sys

from ontrack.cli import main

sys.exit(main())
