"""What a prediction file's reading did not score: the error, and the counts by reason.

A file that cannot be read at all raises :class:`PredictionFileError` at once; a malformed row
or entry and every unmatched key are counted by a :class:`ProblemLog` by category and reason
and left out, or raise with ``strict``. Messages name the file, the row (or entry) and key, and
the field.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

__all__ = ["MAX_EXAMPLES", "PredictionFileError", "ProblemLog"]

#: How many problem messages a summary keeps (all of them are counted).
MAX_EXAMPLES = 20


class PredictionFileError(ValueError):
    """A prediction file that cannot be scored as asked (names file, row or key, field)."""


@dataclass
class ProblemLog:
    """Counts of everything that was not scored, by category and reason.

    Attributes:
        strict: raise :class:`PredictionFileError` at the first problem instead of counting.
        counts: category -> reason -> count (categories: ``malformed``,
            ``samples_without_prediction``, ``predictions_without_sample``).
        normalised: predictions whose probabilities were rescaled.
        examples: the first :data:`MAX_EXAMPLES` messages.
    """

    strict: bool = False
    counts: dict[str, Counter[str]] = field(default_factory=dict)
    normalised: int = 0
    examples: list[str] = field(default_factory=list)

    def report(self, category: str, reason: str, message: str) -> None:
        """Count one problem (or raise with ``strict``)."""
        if self.strict:
            raise PredictionFileError(f"{message} (--strict)")
        self.counts.setdefault(category, Counter())[reason] += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append(message)

    def count(self, category: str) -> dict[str, int]:
        """Reason -> count of one category (empty when none)."""
        return dict(sorted(self.counts.get(category, Counter()).items()))
