"""Third-party notices that say nothing about a run, and the filters that drop them.

Lightning prints device banners and an advert on every ``Trainer``, and torch deprecates a class
that Lightning's pytree copy uses; training (:mod:`ontrack.training.trainer`), evaluation and the
benchmarks drop exactly these messages, and nothing else. No Lightning import here: the filters
act on the standard ``logging`` and ``warnings`` machinery.
"""

from __future__ import annotations

import logging
import warnings

__all__ = ["KNOWN_NOTICES", "KNOWN_WARNINGS", "ignore_known_warnings", "quiet_known_notices"]

#: Third-party messages that say nothing about the run, each matched exactly (regex on the
#: start of the message): torch's deprecation of a class that Lightning's pytree copy uses.
KNOWN_WARNINGS: tuple[tuple[str, type[Warning]], ...] = (
    (r"`isinstance\(treespec, LeafSpec\)` is deprecated", FutureWarning),
)

#: Lightning's rank-zero notices that are not about this run: device banners and an advert.
KNOWN_NOTICES: tuple[str, ...] = ("GPU available:", "TPU available:", "💡 Tip:")


def ignore_known_warnings() -> None:
    """Ignore :data:`KNOWN_WARNINGS` (inside ``warnings.catch_warnings()``: scoped to a run)."""
    for message, category in KNOWN_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)


class _DropNotices(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(KNOWN_NOTICES)


def quiet_known_notices() -> None:
    """Drop :data:`KNOWN_NOTICES` from Lightning's console log.

    A filter on Lightning's rank-zero logger (its info notices go through ``logging``), added
    by :func:`~ontrack.training.trainer.build_trainer` and
    :func:`~ontrack.training.trainer.bare_cpu_trainer` before they build a ``Trainer``, so that the
    command line, the sweep's pool workers and scripts are equally quiet. Only those messages:
    every other Lightning notice and warning still shows. Idempotent.
    """
    log = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropNotices) for f in log.filters):
        log.addFilter(_DropNotices())
