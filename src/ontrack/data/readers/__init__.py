"""Dataset readers: turn recorded data into :class:`~ontrack.data.scene.Scene` objects.

One entry point, :func:`read_scenes`, detects the format of a path and reads everything under
it, counting what it read and skipped in a :class:`ReadReport`. Format detection
(:func:`detect_sources`):

=============================================================  ===============
path                                                           format
=============================================================  ===============
directory with ``dataset_summary.pkl`` / ``dataset_mapping.pkl``  ``scenarionet``
``*.pkl`` file (a scenario), or a directory of loose ``*.pkl``  ``scenarionet``
directory with ``scenario_*.parquet``, or that parquet file    ``av2``
directory with ``city_SE3_egovehicle.feather``                 ``av2-log``
directory with ``*_drivable_area.json``                        map data (used, not a scene)
any other directory                                            searched recursively
=============================================================  ===============

Each format is one :class:`~ontrack.data.readers.registry.Reader` of
:data:`~ontrack.data.readers.registry.READERS` (detect, list units, read); the cache lists and
reads its units through the same readers.

Whole nuScenes scenes from the older ScenarioNet converter (global map frame; see
:mod:`~ontrack.data.readers.nuscenes_maps`) get the GeoJSON drivable area attached when a map
directory is known: passed as ``nuscenes_map_root`` or found by the detection pass under the
path being read. Without one they are still read, with no drivable area, and counted under the
warning ``"no drivable area"``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Literal

from ontrack.data.errors import DataFormatError
from ontrack.data.formats import ATTACK_MANIFEST_FILE, SourceFormat
from ontrack.data.readers.argoverse2 import (
    Av2MapOptions,
    read_av2_log,
    read_av2_map,
    read_av2_scenario,
)
from ontrack.data.readers.nuscenes_maps import (
    attach_nuscenes_drivable_area,
    iter_nuscenes_scenes,
    load_drivable_area_geojson,
    read_nuscenes_scene,
)
from ontrack.data.readers.registry import (
    READERS,
    ReadContext,
    Reader,
    ReaderOptions,
    Source,
    forced_sources,
    reader_for,
    source_name,
)
from ontrack.data.readers.report import ReadReport
from ontrack.data.readers.scenarionet import (
    ScenarioNetOptions,
    iter_scenarionet_dir,
    read_scenarionet_pickle,
)
from ontrack.data.scene import Scene

__all__ = [
    "READERS",
    "Av2MapOptions",
    "DataFormatError",
    "ReadReport",
    "Reader",
    "ScenarioNetOptions",
    "Source",
    "attach_nuscenes_drivable_area",
    "detect_sources",
    "iter_nuscenes_scenes",
    "iter_scenarionet_dir",
    "load_drivable_area_geojson",
    "read_av2_log",
    "read_av2_map",
    "read_av2_scenario",
    "read_nuscenes_scene",
    "read_scenarionet_pickle",
    "read_scenes",
]

_OTHER = "other"


def _is_nuscenes_map_dir(p: Path) -> bool:
    return p.is_dir() and any(p.glob("*_drivable_area.json"))


def _detect_one(p: Path) -> Source | None:
    """The source ``p`` is by itself, asking the registered readers in order."""
    for reader in READERS.values():
        found = reader.detect(p)
        if found is not None:
            return found
    return None


def detect_sources(path: str | os.PathLike[str]) -> tuple[list[Source], list[Path]]:
    """Find the readable sources under ``path`` (see the module table).

    Each registered reader (:data:`~ontrack.data.readers.registry.READERS`) is asked in turn
    whether ``path`` is one of its sources; directories that none claims are searched.

    Args:
        path: a file or directory.

    Returns:
        ``(sources, unrecognised)``: sources in sorted depth-first order, and the files that
        matched no format (they are reported, never silently dropped).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(str(p))
    found = _detect_one(p)
    if found is not None:
        return [found], []
    if p.is_file():
        if p.name.endswith("_drivable_area.json"):
            return [Source("nuscenes-map", p.parent)], []
        return [], [p]
    sources: list[Source] = []
    unrecognised: list[Path] = []
    if _is_nuscenes_map_dir(p):
        sources.append(Source("nuscenes-map", p))
    elif any(f.is_file() for f in p.glob("*.pkl")):
        sources.append(Source("scenarionet", p))
    for child in sorted(p.iterdir()):
        if child.is_dir():
            s, u = detect_sources(child)
            sources.extend(s)
            unrecognised.extend(u)
        elif child.is_file() and not (
            child.suffix == ".pkl"
            or child.name == ATTACK_MANIFEST_FILE
            or (child.name.endswith("_drivable_area.json") and _is_nuscenes_map_dir(p))
        ):
            unrecognised.append(child)
    return sources, unrecognised


def read_scenes(
    path: str | os.PathLike[str],
    format: SourceFormat = "auto",
    *,
    report: ReadReport | None = None,
    on_error: Literal["skip", "raise"] = "skip",
    scenarionet_options: ScenarioNetOptions | None = None,
    av2_map_options: Av2MapOptions | None = None,
    av2_backend: Literal["auto", "av2", "plain"] = "auto",
    nuscenes_map_root: str | os.PathLike[str] | None = None,
    nuscenes_margin: float = 100.0,
) -> Iterator[Scene]:
    """Read every scene under ``path``, whatever its format.

    Args:
        path: a file or directory (see the module table).
        format: force a format for ``path`` itself instead of detecting it (``"auto"``); see
            :data:`~ontrack.data.formats.SourceFormat` (``"synthetic"``: ``path`` is the
            specification ``"synthetic:N[:SEED]"``).
        report: where to count scenes read and skipped, per source ``"<format>:<path>"``; files
            that match no format are counted under ``"other"`` as ``"unrecognised file"``.
        on_error: ``"skip"`` counts a bad file (reason ``"DataFormatError"`` etc.) and goes on;
            ``"raise"`` re-raises.
        scenarionet_options: options for ScenarioNet pickles.
        av2_map_options: options for Argoverse 2 maps.
        av2_backend: ``"av2"``, ``"plain"`` or ``"auto"`` (see
            :func:`~ontrack.data.readers.argoverse2.read_av2_scenario`).
        nuscenes_map_root: directory of nuScenes ``*_drivable_area.json`` files to attach to
            global-frame nuScenes scenes; ``None`` uses one found under ``path``, if any.
        nuscenes_margin: crop margin (m) for those drivable areas.

    Yields:
        Scenes, source by source in sorted order.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        DataFormatError: on a bad file when ``on_error == "raise"``.
    """
    rep = report if report is not None else ReadReport()
    p = Path(path)
    options = ReaderOptions(
        scenarionet=scenarionet_options,
        av2_map=av2_map_options,
        av2_backend=av2_backend,
        nuscenes_margin=nuscenes_margin,
    )
    ctx = ReadContext(options, on_error=on_error)
    if format == "synthetic":
        synthetic = READERS["synthetic"]
        units, _ = synthetic.list_units(Source("synthetic", p))
        for unit in units:
            yield from synthetic.read(Path(unit.path), unit.source, rep, ctx)
        return
    if format == "auto":
        sources, unrecognised = detect_sources(p)
    else:
        sources = forced_sources(
            p, format, (lambda q: []) if nuscenes_map_root is not None else _maps_under
        )
        unrecognised = []
    for f in unrecognised:
        rep.add_skip(_OTHER, "unrecognised file", f)
    map_root = Path(nuscenes_map_root) if nuscenes_map_root is not None else None
    if map_root is None:
        found = [s.path for s in sources if s.format == "nuscenes-map"]
        map_root = found[0] if found else None
    ctx = replace(ctx, map_root=map_root)
    for src in sources:
        if src.format == "nuscenes-map":
            continue
        name = source_name(src)
        rep.counts(name)
        yield from reader_for(src.format).read(src.path, name, rep, ctx)


def _maps_under(path: Path) -> list[Source]:
    """The nuScenes map directories detected under ``path`` (none when it does not exist)."""
    return detect_sources(path)[0] if path.exists() else []
