"""The one counts type of the data layer: what a source gave and what it did not.

Readers count scenes read, skipped files or scenes (by reason), repairs and warnings per source
(:class:`~ontrack.data.readers.report.ReadReport`); sample extraction and the cache add the
windows cut and the candidates skipped (by reason) to the same :class:`SourceCounts`, so that
``data inspect``, ``data prepare``, the cache manifest and :func:`~ontrack.data.sources.
load_samples` all report one set of numbers. Nothing is dropped silently: every item that did
not become a scene or a sample is counted under a reason, and every sample kept without map
metrics (e.g. ``"no_map_coverage"``, see :data:`~ontrack.data.samples.MAP_COVERAGE_DISTANCE`)
is counted under its reason too.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

__all__ = ["NoSamplesError", "SourceCounts", "describe_skips"]


@dataclass
class SourceCounts:
    """Counts of one source.

    Attributes:
        scenes: scenes read.
        windows: samples produced (one per window and target); 0 for a reader's own counts.
        skipped: reason -> files, scenes or candidates that produced nothing. In sample counts
            reader skips are prefixed ``"read: "``.
        repairs: kind -> repaired items inside read scenes (e.g. ``"nan_position"`` steps
            marked invalid).
        warnings: kind -> read scenes with a known shortcoming (e.g. ``"no drivable area"``).
        skipped_files: ``[path, reason]`` of every file or scene a reader skipped (the
            reader's message), so that commands can name them. A reader's own counts leave it
            empty (its :class:`~ontrack.data.readers.report.ReadReport` keeps the items).
        map_undefined: reason -> samples kept (counted in ``windows``) whose map metrics and
            auxiliary map losses are undefined (``"no_map_coverage"``); 0 for a reader's own
            counts.
    """

    scenes: int = 0
    windows: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    repairs: Counter[str] = field(default_factory=Counter)
    warnings: Counter[str] = field(default_factory=Counter)
    skipped_files: list[list[str]] = field(default_factory=list)
    map_undefined: Counter[str] = field(default_factory=Counter)

    def add(self, other: SourceCounts) -> None:
        """Add ``other``'s counts into these."""
        self.scenes += other.scenes
        self.windows += other.windows
        self.skipped.update(other.skipped)
        self.repairs.update(other.repairs)
        self.warnings.update(other.warnings)
        self.skipped_files.extend(other.skipped_files)
        self.map_undefined.update(other.map_undefined)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (reasons sorted)."""
        return {
            "scenes": self.scenes,
            "windows": self.windows,
            "skipped": dict(sorted(self.skipped.items())),
            "repairs": dict(sorted(self.repairs.items())),
            "warnings": dict(sorted(self.warnings.items())),
            "skipped_files": [list(item) for item in self.skipped_files],
            "map_undefined": dict(sorted(self.map_undefined.items())),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SourceCounts:
        """Inverse of :meth:`to_dict`."""
        return cls(
            scenes=int(d["scenes"]),
            windows=int(d["windows"]),
            skipped=Counter(d.get("skipped", {})),
            repairs=Counter(d.get("repairs", {})),
            warnings=Counter(d.get("warnings", {})),
            skipped_files=[list(item) for item in d.get("skipped_files", [])],
            map_undefined=Counter(d.get("map_undefined", {})),
        )


class NoSamplesError(ValueError):
    """A source (raw, synthetic or a prepared cache) gave no sample: nothing can be scored."""


def describe_skips(counts: dict[str, SourceCounts], limit: int = 4) -> str:
    """What the sources did not turn into samples, in one line (the commonest reasons first).

    Returns:
        e.g. ``"5 scenes read; skipped: not fully observed 12, read: DataFormatError 1"``, or
        ``"nothing read"`` when no scene was read and nothing was skipped.
    """
    skipped: Counter[str] = Counter()
    for c in counts.values():
        skipped.update(c.skipped)
    scenes = sum(c.scenes for c in counts.values())
    if not scenes and not skipped:
        return "nothing read"
    text = f"{scenes} scene{'s' if scenes != 1 else ''} read"
    if skipped:
        common = skipped.most_common()
        shown = ", ".join(f"{reason} {n}" for reason, n in common[:limit])
        more = f" and {len(common) - limit} more reasons" if len(common) > limit else ""
        text += f"; skipped: {shown}{more}"
    return text
