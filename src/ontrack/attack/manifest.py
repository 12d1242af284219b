"""The manifest of an attack export: which variant of which original sample each scene file is.

``ontrack attack export`` writes :data:`~ontrack.data.formats.ATTACK_MANIFEST_FILE` next to its
scene files, one row per file (:data:`MANIFEST_COLUMNS`). An evaluation of the export directory
reads it back with :func:`read_attack_manifest`, so that every scored row knows the original
sample, the variant, the protocol and the target's speed scale of its scene (the scene files
themselves only carry the export id as the sample's id).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ontrack._arrow import read_parquet
from ontrack.data.formats import ATTACK_MANIFEST_FILE

__all__ = [
    "MANIFEST_COLUMNS",
    "ExportedVariant",
    "ManifestError",
    "find_attack_manifest",
    "read_attack_manifest",
]

#: The manifest's columns: export id, the original sample's keys, the variant, the protocol, the
#: target's speed scale (1.0 unless slowed down), the format and the file (relative to the
#: output directory).
MANIFEST_COLUMNS = (
    "export_id",
    "sample_id",
    "scenario_id",
    "track_id",
    "kind",
    "power",
    "protocol",
    "speed_scale",
    "format",
    "path",
)


class ManifestError(ValueError):
    """An attack manifest that cannot be read or does not describe the samples given."""


@dataclass(frozen=True)
class ExportedVariant:
    """One exported scene file: the variant of an original sample it holds.

    Attributes:
        export_id: the scene's sample id, ``"{sample_id}#{kind}:{power}"``.
        sample_id: the original sample's id.
        scenario_id: the original sample's scenario.
        track_id: the original sample's target track.
        kind: the attack kind.
        power: the attack power in metres.
        protocol: what was warped (:class:`~ontrack.attack.AttackProtocol`'s value).
        speed_scale: the factor the target was slowed down by (1.0: not slowed).
    """

    export_id: str
    sample_id: str
    scenario_id: str
    track_id: str
    kind: str
    power: float
    protocol: str
    speed_scale: float


def find_attack_manifest(data: str | os.PathLike[str]) -> Path | None:
    """The manifest of an export directory ``data`` (or of the directory above it), else None.

    The parent counts too, so that one format's folder of an export (``EXPORT/scenarionet``)
    is known as attacked as well as the whole export.
    """
    path = Path(data)
    if not path.is_dir():
        return None
    for folder in (path, path.parent):
        if (folder / ATTACK_MANIFEST_FILE).is_file():
            return folder / ATTACK_MANIFEST_FILE
    return None


def read_attack_manifest(file: str | os.PathLike[str]) -> Mapping[str, ExportedVariant]:
    """Export id -> its :class:`ExportedVariant`, in the manifest's order.

    Raises:
        ManifestError: naming the file and column, for an unreadable file, a missing column, a
            null value or an export id given twice.
    """
    import pyarrow as pa

    try:
        table = read_parquet(file)
    except (OSError, pa.ArrowInvalid) as exc:
        raise ManifestError(f"{file}: not a readable attack manifest ({exc})") from exc
    missing = [c for c in MANIFEST_COLUMNS if c not in table.column_names]
    if missing:
        raise ManifestError(
            f"{file}: columns {', '.join(missing)} missing (expected the manifest "
            "`ontrack attack export` writes)"
        )
    columns = {c: table.column(c).to_pylist() for c in MANIFEST_COLUMNS[:8]}
    for name, values in columns.items():
        if any(v is None for v in values):
            raise ManifestError(f"{file}: column {name!r}: null values")
    out: dict[str, ExportedVariant] = {}
    for row in zip(*columns.values(), strict=True):
        eid, sample_id, scenario_id, track_id, kind, power, protocol, scale = row
        variant = ExportedVariant(
            export_id=str(eid),
            sample_id=str(sample_id),
            scenario_id=str(scenario_id),
            track_id=str(track_id),
            kind=str(kind),
            power=float(power),
            protocol=str(protocol),
            speed_scale=float(scale),
        )
        if variant.export_id in out:
            raise ManifestError(f"{file}: column 'export_id': {variant.export_id!r} twice")
        out[variant.export_id] = variant
    return out
