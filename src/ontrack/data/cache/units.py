"""Sources split into units, read one at a time into samples with their counts.

A unit is one scenario pickle, one Argoverse 2 scenario or log directory, or one synthetic scene.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.counts import NoSamplesError, SourceCounts
from ontrack.data.formats import SourceFormat
from ontrack.data.readers import (
    ReadReport,
    detect_sources,
)
from ontrack.data.readers.registry import (
    READERS,
    ReadContext,
    ReaderOptions,
    Source,
    Unit,
    forced_sources,
    is_synthetic_spec,
    reader_for,
)
from ontrack.data.samples import (
    NO_MAP_COVERAGE,
    AgentSample,
    SampleConfig,
    SceneContext,
    extract_samples,
    resample_scene,
)
from ontrack.data.scene import Scene


def list_units(
    source: str | os.PathLike[str],
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
) -> tuple[list[Unit], list[tuple[str, str, str]], str | None]:
    """Split a source into units.

    Args:
        source: a path (file or directory, searched as :func:`~ontrack.data.readers.read_scenes`
            does) or, for synthetic scenes, ``"synthetic:N[:SEED]"``.
        format: force a format (``"nuscenes-mini"`` = a ScenarioNet directory of whole nuScenes
            scenes that needs a drivable-area map directory).
        options: reader options.

    Returns:
        ``(units, listing_skips, map_root)``: units in a stable order; ``(source, reason, path)``
        for each file that cannot become a unit (unrecognised, missing, not in a dataset
        index); the nuScenes map directory that will be attached (or None).

    Raises:
        FileNotFoundError: if ``source`` is a path that does not exist.
        ValueError: for a malformed synthetic specification or a format that does not match.
        NoSamplesError: when the source holds no unit at all (an empty directory, only
            unrecognised files, ``synthetic:0``): checked before anything is read.
    """
    opts = options or ReaderOptions()
    if format == "synthetic" or (format == "auto" and is_synthetic_spec(source)):
        seeds, _ = READERS["synthetic"].list_units(Source("synthetic", Path(str(source))))
        if not seeds:
            raise NoSamplesError(f"{source}: no synthetic scene requested (N = 0)")
        return seeds, [], None
    p = Path(source).resolve()
    if not p.exists():
        raise FileNotFoundError(f"source {p} does not exist")
    skips: list[tuple[str, str, str]] = []
    if format == "auto":
        found, unrecognised = detect_sources(p)
        skips.extend(("other", "unrecognised file", str(f)) for f in unrecognised)
    else:
        known = opts.nuscenes_map_root is not None
        found = forced_sources(p, format, lambda q: [] if known else detect_sources(q)[0])
    map_root = opts.nuscenes_map_root
    if map_root is None:
        roots = [str(s.path) for s in found if s.format == "nuscenes-map"]
        map_root = roots[0] if roots else None
    if format == "nuscenes-mini" and map_root is None:
        raise ValueError(
            f"format nuscenes-mini: no *_drivable_area.json under {p}; pass nuscenes_map_root"
        )
    units: list[Unit] = []
    for src in found:
        if src.format == "nuscenes-map":
            continue
        got, listing_skips = reader_for(src.format).list_units(src)
        units.extend(got)
        skips.extend(listing_skips)
    if not units:
        found_text = (
            f"{len(skips)} file{'s' if len(skips) != 1 else ''} not readable, e.g. "
            f"{skips[0][2]} ({skips[0][1]})"
            if skips
            else "no file at all"
        )
        raise NoSamplesError(f"{p}: nothing any reader can read ({found_text})")
    return units, skips, map_root


def read_unit(
    unit: Unit, options: ReaderOptions | None = None, map_root: str | None = None
) -> tuple[list[Scene], ReadReport]:
    """Read the scenes of one unit; reader skips, repairs and warnings land in the report."""
    opts = options or ReaderOptions()
    if unit.format not in READERS:
        raise ValueError(f"unit {unit.path}: unknown format {unit.format!r}")
    context = ReadContext(opts, Path(map_root) if map_root is not None else None)
    rep = ReadReport()
    scenes = list(READERS[unit.format].read(Path(unit.path), unit.source, rep, context))
    return scenes, rep


def _unit_counts(unit: Unit, rep: ReadReport) -> SourceCounts:
    c = SourceCounts()
    for sc in rep.sources.values():
        c.scenes += sc.scenes
        c.skipped.update({f"read: {k}": v for k, v in sc.skipped.items()})
        c.repairs.update(sc.repairs)
        c.warnings.update(sc.warnings)
    c.skipped_files.extend([path, message] for _, path, message in rep.skipped_items)
    return c


def _add_samples(counts: SourceCounts, unit: Unit, got: list[AgentSample], skipped: Any) -> None:
    """Label a scene's samples with their unit's source and count them into ``counts``."""
    for s in got:
        s.extras["source_name"] = unit.source
    counts.windows += len(got)
    counts.skipped.update(skipped)
    uncovered = sum(not s.extras.get("map_coverage", True) for s in got)
    if uncovered:
        counts.map_undefined[NO_MAP_COVERAGE] += uncovered


def iter_unit_samples(
    units: Sequence[Unit],
    config: SampleConfig,
    options: ReaderOptions | None = None,
    map_root: str | None = None,
) -> Iterator[tuple[Unit, list[AgentSample], SourceCounts]]:
    """Read each unit and extract its samples (serially), with the unit's counts.

    Each sample's ``extras["source_name"]`` is set to its unit's source. Samples without map
    coverage (``extras["map_coverage"]`` False) are counted in the counts' ``map_undefined``
    under ``"no_map_coverage"``.
    """
    for unit in units:
        scenes, rep = read_unit(unit, options, map_root)
        counts = _unit_counts(unit, rep)
        samples: list[AgentSample] = []
        for scene in scenes:
            got, skipped = extract_samples(scene, config)
            _add_samples(counts, unit, got, skipped)
            samples.extend(got)
        yield unit, samples, counts


def iter_unit_samples_in_context(
    units: Sequence[Unit],
    config: SampleConfig,
    options: ReaderOptions | None = None,
    map_root: str | None = None,
) -> Iterator[tuple[Unit, list[AgentSample], list[SceneContext], SourceCounts]]:
    """:func:`iter_unit_samples` with the scene context each sample was cut from.

    The cache stores map rows as references into these world-frame contexts. Each scene's
    context is built here for every valid track position (a superset of its samples'
    origins, which keeps every ring the samples' crops need: the samples are the same).
    """
    for unit in units:
        scenes, rep = read_unit(unit, options, map_root)
        counts = _unit_counts(unit, rep)
        samples: list[AgentSample] = []
        contexts: list[SceneContext] = []
        for raw in scenes:
            scene = resample_scene(raw, config.sample_rate_hz)
            tracks = scene.tracks
            origins = np.asarray(tracks.position[tracks.valid], dtype=np.float64)[:, :2]
            context = SceneContext.build(scene, config, origins if len(origins) else None)
            got, skipped = extract_samples(scene, config, context)
            _add_samples(counts, unit, got, skipped)
            samples.extend(got)
            contexts.extend([context] * len(got))
        yield unit, samples, contexts, counts
