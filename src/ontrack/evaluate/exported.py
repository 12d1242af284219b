"""Rows scored on an attack export, labelled as the attacked rows of ``evaluate --attack``.

A directory written by ``ontrack attack export`` reads back as one sample per scene file, keyed
by its export id ``"{sample_id}#{kind}:{power}"``. Scored as they are, those rows would look like
original scenes. :func:`label_export_rows` gives each row what ``evaluate CKPT --attack`` gives
its attacked rows, from the export's manifest (:mod:`ontrack.attack.manifest`): the original
``sample_id`` / ``scenario_id`` / ``track_id``, ``attack_kind``, ``attack_power`` and
``attack_speed_scale``, in the manifest's order (sample by sample, variants in the order
exported); the summary then records the variants and the protocol (:class:`ExportAttack`). So
``ontrack report`` reads an export evaluation like any attacked one, and pairs it with an
evaluation of the original source by the original sample ids.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from ontrack.attack.manifest import (
    ExportedVariant,
    ManifestError,
    find_attack_manifest,
    read_attack_manifest,
)
from ontrack.formats.evaluation.files import ATTACK_SPEED_SCALE_COLUMN, variant_label

__all__ = ["AttackExport", "ExportAttack", "attack_export_of", "label_export_rows"]


@dataclass(frozen=True)
class AttackExport:
    """The manifest of the export an evaluation reads.

    Attributes:
        manifest: the manifest file.
        variants: export id -> the variant its scene holds.
    """

    manifest: Path
    variants: Mapping[str, ExportedVariant]


@dataclass(frozen=True)
class ExportAttack:
    """What the summary records of the scored export rows.

    Attributes:
        variants: the variants scored, as ``"KIND:POWER"`` (``settings.attack``), in order.
        protocol: their one protocol (``settings.attack_protocol``).
        speed_corrected: rows whose target was slowed down (``counts.speed_corrected``).
    """

    variants: tuple[str, ...]
    protocol: str
    speed_corrected: int


def attack_export_of(data: str) -> AttackExport | None:
    """The export ``data`` is (its manifest read), or None for any other source.

    Raises:
        ManifestError: for an unreadable manifest.
    """
    manifest = find_attack_manifest(data)
    if manifest is None:
        return None
    return AttackExport(manifest, read_attack_manifest(manifest))


def label_export_rows(per_sample: pa.Table, export: AttackExport) -> tuple[pa.Table, ExportAttack]:
    """The rows of per_sample.parquet scored on exported scenes, as attacked rows (module docs).

    Args:
        per_sample: rows whose ``sample_id`` is an export id (the scenes' own sample ids).
        export: the export's manifest.

    Returns:
        The rows relabelled and sorted into the manifest's order, and the summary's record.

    Raises:
        ManifestError: naming the manifest, when a row's sample is not in it, or the rows were
            exported under more than one protocol.
    """
    ids = per_sample.column("sample_id").to_pylist()
    missing = [i for i in ids if i not in export.variants]
    if missing:
        raise ManifestError(
            f"{export.manifest}: {len(missing)} scored samples are not in the export's manifest "
            f"(first: {missing[0]!r}); evaluate the export directory as `ontrack attack export` "
            "wrote it"
        )
    position = {eid: k for k, eid in enumerate(export.variants)}
    table = per_sample.take(pa.array(np.argsort([position[i] for i in ids], kind="stable")))
    rows = [export.variants[i] for i in table.column("sample_id").to_pylist()]
    protocols = sorted({v.protocol for v in rows})
    if len(protocols) > 1:
        raise ManifestError(
            f"{export.manifest}: scenes exported under several protocols ({', '.join(protocols)});"
            " their attacked values measure different things: evaluate one protocol at a time"
        )
    replaced = {
        "sample_id": pa.array([v.sample_id for v in rows], pa.string()),
        "scenario_id": pa.array([v.scenario_id for v in rows], pa.string()),
        "track_id": pa.array([v.track_id for v in rows], pa.string()),
        "attack_kind": pa.array([v.kind for v in rows], pa.string()),
        "attack_power": pa.array([v.power for v in rows], pa.float64()),
        ATTACK_SPEED_SCALE_COLUMN: pa.array([v.speed_scale for v in rows], pa.float64()),
    }
    for name, values in replaced.items():
        table = table.set_column(table.schema.get_field_index(name), name, values)
    labels = tuple(dict.fromkeys(variant_label(v.kind, v.power) for v in rows))
    record = ExportAttack(
        variants=labels,
        protocol=protocols[0] if protocols else "",
        speed_corrected=sum(v.speed_scale < 1.0 for v in rows),
    )
    return table, record
