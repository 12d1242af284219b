"""``ontrack attack export``: attacked scenes as files, so that any model can be scored on them.

For every sample of a raw source (selected, and its skips counted, exactly as ``ontrack
evaluate`` and ``data export`` select them) and every attack variant, the sample's scene is bent
by :func:`~ontrack.attack.scene_warp.warp_scene` in the target's frame at the sample's current
step and written as one scene file whose id is the export id ``"{sample_id}#{kind}:{power}"``
(:func:`export_id`). Reading the directory back (``ontrack evaluate --data DIR``, or any reader
of the format) gives one sample per file, keyed by its export id.

Layout of the output directory (claimed atomically, never overwritten)::

    attack_manifest.parquet     one row per file (:data:`MANIFEST_COLUMNS`)
    scenarionet/                ScenarioNet pickles + dataset_summary.pkl / dataset_mapping.pkl
        sd_<dataset>_<safe id>.pkl
    av2/                        the Argoverse 2 motion-forecasting layout
        <safe id>/scenario_<safe id>.parquet, log_map_archive_<safe id>.json

File names replace every character outside ``[A-Za-z0-9._-]`` by ``_`` (the ids hold ``/``,
``@``, ``#`` and ``:``); the files themselves and the manifest hold the real ids.

How the export relates to ``ontrack evaluate CKPT --data SOURCE --attack V``: the attacked
samples there are cut from the original scene and then warped; here the scene is warped and
then cut. Agents, ground truth, the area boundary and the centrelines of the two agree to float32
precision where both see them (measured on the shared nuScenes, Argoverse 2 and Waymo samples);
they differ where cropping and warping do not commute (see
:mod:`~ontrack.attack.scene_warp`): the map pieces near the 200 m crop circle, the model-input
polyline pieces (window border, nearest-first selection, resampling after the warp), the order of
the other agents (nearest at the current step of the bent scene) and, with the ``paper``
protocol, the centrelines (one map in a file: the released code keeps its direction-metric
centrelines unbent while it bends the model's lanes).
"""

from __future__ import annotations

import os
import re
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from ontrack.attack.manifest import MANIFEST_COLUMNS
from ontrack.attack.scene import _check_protocol
from ontrack.attack.scene_warp import warp_scene
from ontrack.attack.warps import AttackProtocol, AttackVariant
from ontrack.data.formats import ATTACK_MANIFEST_FILE
from ontrack.formats.evaluation.files import variant_label

if TYPE_CHECKING:
    from ontrack.data.cache import ReaderOptions, SourceFormat
    from ontrack.data.samples import SampleConfig
    from ontrack.data.scene import Scene

__all__ = [
    "MANIFEST_COLUMNS",
    "AttackExportResult",
    "ExportFormat",
    "export_attacked_scenes",
    "export_id",
    "safe_file_name",
]

#: What ``--format`` accepts: ``auto`` writes Argoverse 2 scenes for Argoverse 2 sources and
#: ScenarioNet pickles for every other source.
ExportFormat = Literal["auto", "scenarionet", "av2"]

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


def export_id(sample_id: str, kind: str, power: float) -> str:
    """``"{sample_id}#{kind}:{power}"`` (the variant as :func:`variant_label` writes it)."""
    return f"{sample_id}#{variant_label(kind, power)}"


def safe_file_name(identifier: str) -> str:
    """``identifier`` with every character outside ``[A-Za-z0-9._-]`` replaced by ``_``."""
    return _UNSAFE.sub("_", identifier)


@dataclass
class AttackExportResult:
    """What :func:`export_attacked_scenes` wrote.

    Attributes:
        out: the output directory.
        samples: samples exported.
        variants: variants per sample.
        files: scene files written (``samples * variants``).
        seconds: wall time of reading, warping and writing.
        skipped: reason -> candidates of the source that did not become samples.
        speed_corrected: files whose target was slowed down.
        formats: format -> files written.
    """

    out: Path
    samples: int
    variants: int
    files: int
    seconds: float
    skipped: dict[str, int] = field(default_factory=dict)
    speed_corrected: int = 0
    formats: dict[str, int] = field(default_factory=dict)

    @property
    def throughput(self) -> float:
        """Scene files (samples x variants) written per second."""
        return self.files / self.seconds if self.seconds > 0 else float("inf")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (``--json``)."""
        return {
            "out": str(self.out),
            "samples": self.samples,
            "variants": self.variants,
            "files": self.files,
            "seconds": self.seconds,
            "throughput_per_second": self.throughput,
            "skipped": self.skipped,
            "speed_corrected": self.speed_corrected,
            "formats": self.formats,
        }


def _format_of(unit_format: str, requested: ExportFormat) -> str:
    if requested != "auto":
        return requested
    return "av2" if unit_format in ("av2", "av2-log") else "scenarionet"


class _Writer:
    """Writes bent scenes into the claimed directory and keeps the manifest rows."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.rows: dict[str, list[Any]] = {c: [] for c in MANIFEST_COLUMNS}
        self.summaries: dict[str, Any] = {}
        self.names: set[str] = set()

    def _name(self, base: str) -> str:
        name, k = base, 1
        while name in self.names:  # two ids that differ only in unsafe characters
            k += 1
            name = f"{base}-{k}"
        self.names.add(name)
        return name

    def write(self, scene: Scene, target: int, fmt: str, details: dict[str, Any]) -> str:
        eid = scene.scenario_id
        if fmt == "av2":
            from ontrack.data.writers.argoverse2 import write_av2_scenario

            name = self._name(safe_file_name(eid))
            folder = self.out / "av2" / name
            write_av2_scenario(scene, folder, name, sample_ids={target: eid}, metadata=details)
            return str(folder.relative_to(self.out))
        from ontrack.data.writers.scenarionet import scenario_dict, write_scenarionet_pickle

        name = self._name(f"sd_{safe_file_name(scene.source)}_{safe_file_name(eid)}") + ".pkl"
        folder = self.out / "scenarionet"
        folder.mkdir(exist_ok=True)
        write_scenarionet_pickle(
            scene, folder / name, sample_ids={target: eid}, extra_metadata=details
        )
        meta = scenario_dict(scene, sample_ids={target: eid}, extra_metadata=details)["metadata"]
        self.summaries[name] = {k: v for k, v in meta.items() if k != "ts"}
        return str((folder / name).relative_to(self.out))

    def finish(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        from ontrack.data.writers.scenarionet import write_scenarionet_index
        from ontrack.io import atomic_write_bytes

        if self.summaries:
            write_scenarionet_index(self.out / "scenarionet", self.summaries)
        table = pa.table(self.rows)
        atomic_write_bytes(self.out / ATTACK_MANIFEST_FILE, lambda f: pq.write_table(table, f))


def export_attacked_scenes(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    variants: Sequence[AttackVariant | tuple[str, float]],
    *,
    protocol: AttackProtocol | str = AttackProtocol.FAITHFUL,
    speed_correction: bool | None = None,
    config: SampleConfig | None = None,
    source_format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
    format: ExportFormat = "auto",
    limit: int | None = None,
    progress: bool | None = None,
) -> AttackExportResult:
    """Write one attacked scene file per (sample, variant) of a raw source (module docs).

    Args:
        source: a raw source (a path the readers accept, or ``"synthetic:N[:SEED]"``); a
            prepared cache holds samples, not scenes, and is refused.
        out: the output directory; it must be absent or empty (never overwritten).
        variants: ``(kind, power)`` pairs (:func:`~ontrack.attack.parse_variants`).
        protocol: what is warped (:class:`~ontrack.attack.AttackProtocol`).
        speed_correction: slow each target down to its variant's feasibility limit (as
            ``evaluate --speed-correction``); its scale is in the manifest.
        config: sample settings (which samples, their history window).
        source_format: force the source's format.
        options: reader options.
        format: the files' format (:data:`ExportFormat`).
        limit: export only the first ``limit`` samples.
        progress: a progress bar on standard error (None: when it is a terminal).

    Raises:
        ValueError: no variant, an unknown protocol or format, a bad limit, a cache directory,
            the speed correction with the paper protocol.
        FileNotFoundError: a source that does not exist.
        OutputExistsError: ``out`` holds anything.
        NoSamplesError: the source gives no sample.
    """
    from ontrack.data.cache import list_units
    from ontrack.data.counts import NoSamplesError
    from ontrack.data.samples import SampleConfig
    from ontrack.data.sources import is_cache_dir
    from ontrack.io import claim_output_dir
    from ontrack.progress import progress_bar

    chosen = [AttackVariant(str(k), float(p)) for k, p in variants]
    how, speed_correction = _check_protocol(protocol, speed_correction)
    if not chosen:
        raise ValueError("variants: expected at least one (kind, power)")
    if format not in ("auto", "scenarionet", "av2"):
        raise ValueError(f"format: expected auto, scenarionet or av2, got {format!r}")
    if limit is not None and limit < 1:
        raise ValueError(f"limit: expected a positive number of samples, got {limit}")
    if is_cache_dir(source):
        raise ValueError(f"{source}: a prepared cache holds samples, not scenes; pass its source")
    cfg = config or SampleConfig()
    units, skips, map_root = list_units(source, source_format, options)
    result = AttackExportResult(Path(out), 0, len(chosen), 0, 0.0)
    start = time.perf_counter()
    with claim_output_dir(out, what=f"--out {out}") as directory:
        writer = _Writer(directory)
        skipped, formats = _export_units(
            _Job(
                units, skips, map_root, options, cfg, chosen, how, speed_correction, format, limit
            ),
            writer,
            result,
            progress_bar(
                f"exporting attacked scenes of {source}", len(units), unit="file", show=progress
            ),
        )
        if result.samples == 0:
            raise NoSamplesError(f"{source}: no samples to export ({dict(skipped)})")
        writer.finish()
    result.seconds = time.perf_counter() - start
    result.skipped = dict(sorted(skipped.items()))
    result.formats = dict(formats)
    return result


@dataclass(frozen=True)
class _Job:
    """What :func:`export_attacked_scenes` exports, checked."""

    units: Sequence[Any]
    skips: Sequence[tuple[str, str, str]]
    map_root: str | None
    options: ReaderOptions | None
    config: SampleConfig
    variants: Sequence[AttackVariant]
    protocol: AttackProtocol
    speed_correction: bool
    format: ExportFormat
    limit: int | None


def _export_units(
    job: _Job, writer: _Writer, result: AttackExportResult, bar: Any
) -> tuple[Counter[str], Counter[str]]:
    """Read every unit, cut its samples and write their variants; ``(skipped, formats)``."""
    from ontrack.data.cache import read_unit
    from ontrack.data.samples import extract_samples, resample_scene

    skipped: Counter[str] = Counter(f"read: {reason}" for _, reason, _ in job.skips)
    formats: Counter[str] = Counter()
    try:
        for unit in job.units:
            scenes, report = read_unit(unit, job.options, job.map_root)
            for sc in report.sources.values():
                skipped.update({f"read: {k}": v for k, v in sc.skipped.items()})
            for scene in scenes:
                scene = resample_scene(scene, job.config.sample_rate_hz)
                samples, why = extract_samples(scene, job.config)
                skipped.update(why)
                fmt = _format_of(unit.format, job.format)
                for sample in samples:
                    if job.limit is not None and result.samples >= job.limit:
                        break
                    _export_sample(writer, scene, sample, job, fmt, result)
                    formats[fmt] += len(job.variants)
            bar.advance(note=f"{result.files} files")
            if job.limit is not None and result.samples >= job.limit:
                break
    finally:
        bar.close()
    return skipped, formats


def _export_sample(
    writer: _Writer,
    scene: Scene,
    sample: Any,
    job: _Job,
    fmt: str,
    result: AttackExportResult,
) -> None:
    """Every variant of one sample's scene, written, with its manifest rows."""
    target = int(sample.extras["target_index"])
    current = int(sample.extras["current_index"])
    protocol, cfg = job.protocol, job.config
    for kind, power in job.variants:
        eid = export_id(sample.sample_id, str(kind), power)
        bent, scale = warp_scene(
            scene,
            target,
            current,
            str(kind),
            power,
            protocol=protocol,
            speed_correction=job.speed_correction,
            history_steps=cfg.history_steps,
            dt=1.0 / cfg.sample_rate_hz,
            scenario_id=eid,
        )
        details = {
            "export_id": eid,
            "sample_id": sample.sample_id,
            "kind": str(kind),
            "power": float(power),
            "protocol": protocol.value,
            "speed_scale": scale,
        }
        path = writer.write(bent, target, fmt, details)
        row = {
            **details,
            "scenario_id": sample.scenario_id,
            "track_id": sample.track_id,
            "format": fmt,
            "path": path,
        }
        for column in MANIFEST_COLUMNS:
            writer.rows[column].append(row[column])
        result.files += 1
        result.speed_corrected += int(scale < 1.0)
    result.samples += 1
