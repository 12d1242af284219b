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

Whole nuScenes scenes from the older ScenarioNet converter (global map frame; see
:mod:`~ontrack.data.readers.nuscenes_maps`) get the GeoJSON drivable area attached when a map
directory is known: passed as ``nuscenes_map_root`` or found by the detection pass under the
path being read. Without one they are still read, with no drivable area, and counted under the
warning ``"no drivable area"``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ontrack.data.errors import DataFormatError
from ontrack.data.readers.argoverse2 import (
    Av2MapOptions,
    is_av2_log_dir,
    is_av2_scenario_dir,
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
from ontrack.data.readers.report import ReadReport, SourceCounts
from ontrack.data.readers.scenarionet import (
    INDEX_FILES,
    ScenarioNetOptions,
    is_scenarionet_dir,
    iter_scenarionet_dir,
    read_scenarionet_pickle,
)
from ontrack.data.scene import Scene

__all__ = [
    "Av2MapOptions",
    "DataFormatError",
    "ReadReport",
    "ScenarioNetOptions",
    "Source",
    "SourceCounts",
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

Format = Literal["auto", "scenarionet", "av2", "av2-log"]
_OTHER = "other"


@dataclass(frozen=True)
class Source:
    """One readable thing found by :func:`detect_sources`.

    Attributes:
        format: ``"scenarionet"``, ``"scenarionet-file"`` (a single pickle), ``"av2"``,
            ``"av2-log"`` or ``"nuscenes-map"`` (GeoJSON drivable areas; no scenes).
        path: the directory or file.
    """

    format: str
    path: Path


def _is_nuscenes_map_dir(p: Path) -> bool:
    return p.is_dir() and any(p.glob("*_drivable_area.json"))


def detect_sources(path: str | os.PathLike[str]) -> tuple[list[Source], list[Path]]:
    """Find the readable sources under ``path`` (see the module table).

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
    if p.is_file():
        if p.name in INDEX_FILES:
            return [Source("scenarionet", p.parent)], []
        if p.suffix == ".pkl":
            return [Source("scenarionet-file", p)], []
        if p.suffix == ".parquet" and p.name.startswith("scenario_"):
            return [Source("av2", p)], []
        if p.name.endswith("_drivable_area.json"):
            return [Source("nuscenes-map", p.parent)], []
        return [], [p]
    if is_scenarionet_dir(p):
        return [Source("scenarionet", p)], []
    if is_av2_log_dir(p):
        return [Source("av2-log", p)], []
    if is_av2_scenario_dir(p):
        return [Source("av2", p)], []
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
            or (child.name.endswith("_drivable_area.json") and _is_nuscenes_map_dir(p))
        ):
            unrecognised.append(child)
    return sources, unrecognised


def _needs_nuscenes_area(scene: Scene) -> bool:
    return (
        scene.source == "nuscenes"
        and bool(scene.attributes.get("legacy_nuscenes_converter"))
        and scene.attributes.get("drivable_area_source") == "none"
    )


def read_scenes(
    path: str | os.PathLike[str],
    format: Format = "auto",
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
        format: force a format for ``path`` itself instead of detecting it (``"auto"``).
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
    if format == "auto":
        sources, unrecognised = detect_sources(p)
    else:
        fmt = "scenarionet-file" if (format == "scenarionet" and p.is_file()) else format
        sources, unrecognised = [Source(fmt, p)], []
    for f in unrecognised:
        rep.add_skip(_OTHER, "unrecognised file", f)
    map_root = Path(nuscenes_map_root) if nuscenes_map_root is not None else None
    if map_root is None:
        found = [s.path for s in sources if s.format == "nuscenes-map"]
        map_root = found[0] if found else None

    for src in sources:
        if src.format == "nuscenes-map":
            continue
        name = f"{src.format.removesuffix('-file')}:{src.path}"
        rep.counts(name)
        if src.format == "scenarionet":
            yield from _scenarionet_stream(
                src, name, rep, on_error, scenarionet_options, map_root, nuscenes_margin
            )
            continue
        try:
            if src.format == "scenarionet-file":
                scene = read_scenarionet_pickle(src.path, scenarionet_options)
                scene = _maybe_attach(scene, name, rep, map_root, nuscenes_margin)
            elif src.format == "av2":
                scene = read_av2_scenario(src.path, av2_map_options, backend=av2_backend)
            elif src.format == "av2-log":
                scene = read_av2_log(src.path, av2_map_options, backend=av2_backend)
            else:  # pragma: no cover - formats are closed above
                raise ValueError(f"unknown format {src.format!r}")
        except (DataFormatError, FileNotFoundError) as exc:
            if on_error == "raise":
                raise
            rep.add_skip(name, type(exc).__name__, src.path, str(exc))
            continue
        rep.add_read(name, scene.attributes.get("repairs"))
        yield scene


def _maybe_attach(
    scene: Scene, name: str, rep: ReadReport, map_root: Path | None, margin: float
) -> Scene:
    if not _needs_nuscenes_area(scene):
        return scene
    if map_root is None:
        rep.add_warning(name, "no drivable area")
        return scene
    return attach_nuscenes_drivable_area(scene, map_root, margin)


def _scenarionet_stream(
    src: Source,
    name: str,
    rep: ReadReport,
    on_error: Literal["skip", "raise"],
    options: ScenarioNetOptions | None,
    map_root: Path | None,
    margin: float,
) -> Iterator[Scene]:
    # iter_scenarionet_dir counts into a private report so that the attach step can still turn a
    # read scene into a skip; merge its skips under our source name.
    inner = ReadReport()
    for scene in iter_scenarionet_dir(src.path, options, report=inner, on_error=on_error):
        try:
            scene = _maybe_attach(scene, name, rep, map_root, margin)
        except (KeyError, FileNotFoundError, DataFormatError) as exc:
            if on_error == "raise":
                raise
            rep.add_skip(name, "no drivable area", scene.attributes["path"], str(exc))
            continue
        rep.add_read(name, scene.attributes.get("repairs"))
        yield scene
    for c in inner.sources.values():
        rep.counts(name).skipped.update(c.skipped)
    rep.skipped_items.extend((name, path, msg) for _, path, msg in inner.skipped_items)
