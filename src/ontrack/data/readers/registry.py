"""The reader registry: one :class:`Reader` per unit format, used by every dispatcher.

:func:`~ontrack.data.readers.detect_sources` asks each registered reader whether a path is
one of its sources, :func:`~ontrack.data.readers.read_scenes` and the cache's
:func:`~ontrack.data.cache.read_unit` read through :meth:`Reader.read`, and the cache's
:func:`~ontrack.data.cache.list_units` splits sources into :class:`Unit` s with
:meth:`Reader.list_units`. The user-facing format names are
:data:`ontrack.data.formats.SourceFormat`; :func:`forced_sources` turns a forced one into the
sources to read.

Unit formats (:data:`READERS`, in detection order): ``"scenarionet"`` (a dataset directory, a
directory of loose pickles or one pickle, found as ``"scenarionet-file"``), ``"av2-log"``,
``"av2"`` and ``"synthetic"`` (specifications ``"synthetic:N[:SEED]"``, never found under a
path).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.formats import SourceFormat
from ontrack.data.readers.argoverse2 import (
    Av2MapOptions,
    is_av2_log_dir,
    is_av2_scenario_dir,
    read_av2_log,
    read_av2_scenario,
)
from ontrack.data.readers.nuscenes_maps import attach_nuscenes_drivable_area
from ontrack.data.readers.report import ReadReport
from ontrack.data.readers.scenarionet import (
    ScenarioNetOptions,
    index_scenarionet_dir,
    is_scenarionet_dir,
    iter_scenarionet_dir,
    read_scenarionet_pickle,
)
from ontrack.data.readers.scenarionet.dataset import INDEX_FILES
from ontrack.data.scene import Scene
from ontrack.data.synthetic import SyntheticConfig, generate_scene

__all__ = [
    "READERS",
    "ReadContext",
    "Reader",
    "ReaderOptions",
    "Source",
    "Unit",
    "files_under",
    "forced_sources",
    "is_synthetic_spec",
    "reader_for",
    "source_name",
]

#: ``(source, reason, path)`` of a file that cannot become a unit.
ListingSkip = tuple[str, str, str]


@dataclass(frozen=True)
class Source:
    """One readable thing found by :func:`~ontrack.data.readers.detect_sources`.

    Attributes:
        format: ``"scenarionet"``, ``"scenarionet-file"`` (a single pickle), ``"av2"``,
            ``"av2-log"``, ``"synthetic"`` (the path is the specification) or
            ``"nuscenes-map"`` (GeoJSON drivable areas; no scenes).
        path: the directory or file.
    """

    format: str
    path: Path


@dataclass(frozen=True)
class Unit:
    """The smallest piece of a source that is read on its own.

    Attributes:
        source: the source it belongs to, ``"<format>:<path>"`` (counts are kept per source).
        format: ``"scenarionet"`` (one pickle), ``"av2"``, ``"av2-log"`` or ``"synthetic"``.
        path: the file or directory; for ``synthetic`` the scene's seed.
        files: the files whose size and modification time enter the cache key.
    """

    source: str
    format: str
    path: str
    files: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReaderOptions:
    """Reader settings that change what the readers produce (all enter the cache key).

    Attributes:
        scenarionet: options for ScenarioNet pickles.
        av2_map: options for Argoverse 2 maps.
        av2_backend: ``"auto"``, ``"av2"`` or ``"plain"``.
        nuscenes_map_root: directory of nuScenes ``*_drivable_area.json`` files for global-frame
            nuScenes scenes; None uses one found under the source path.
        nuscenes_margin: crop margin (m) of those drivable areas.
        synthetic: generator settings for the ``synthetic`` format.
    """

    scenarionet: ScenarioNetOptions | None = None
    av2_map: Av2MapOptions | None = None
    av2_backend: Literal["auto", "av2", "plain"] = "auto"
    nuscenes_map_root: str | None = None
    nuscenes_margin: float = 100.0
    synthetic: SyntheticConfig | None = None


@dataclass(frozen=True)
class ReadContext:
    """What a reader needs besides the path.

    Attributes:
        options: the reader options (their ``nuscenes_map_root`` is resolved into
            ``map_root`` by the caller).
        map_root: directory of nuScenes ``*_drivable_area.json`` files for global-frame
            nuScenes scenes, or None.
        on_error: ``"skip"`` counts a bad file and goes on; ``"raise"`` re-raises.
    """

    options: ReaderOptions = field(default_factory=ReaderOptions)
    map_root: Path | None = None
    on_error: Literal["skip", "raise"] = "skip"


class Reader(Protocol):
    """A source format: how it is detected, split into units and read."""

    @property
    def format(self) -> str:
        """The unit format this reader reads (a key of :data:`READERS`)."""
        ...

    def detect(self, path: Path) -> Source | None:
        """The source ``path`` is by itself (without searching below it), or None."""
        ...

    def list_units(self, source: Source) -> tuple[list[Unit], list[ListingSkip]]:
        """The units of one source in a stable order, and the files that cannot become one."""
        ...

    def read(
        self, path: Path, name: str, report: ReadReport, context: ReadContext
    ) -> Iterator[Scene]:
        """Yield the scenes of a source or unit at ``path``, counted under ``name``.

        Raises:
            DataFormatError: on a bad file when ``context.on_error == "raise"``.
        """
        ...


def files_under(path: Path) -> tuple[str, ...]:
    """``path`` itself when it is a file, else every file below it, sorted."""
    if path.is_file():
        return (str(path),)
    return tuple(str(p) for p in sorted(path.rglob("*")) if p.is_file())


def source_name(source: Source) -> str:
    """``"<format>:<path>"``, the name counts are kept under (a single pickle is scenarionet)."""
    return f"{source.format.removesuffix('-file')}:{source.path}"


def _read_one(
    load: Callable[[], Scene], path: Path, name: str, rep: ReadReport, ctx: ReadContext
) -> Iterator[Scene]:
    """One scene from one file: counted as read, or as skipped with the error's type."""
    try:
        scene = load()
    except (DataFormatError, FileNotFoundError) as exc:
        if ctx.on_error == "raise":
            raise
        rep.add_skip(name, type(exc).__name__, path, str(exc))
        return
    rep.add_read(name, scene.attributes.get("repairs"))
    yield scene


def _needs_nuscenes_area(scene: Scene) -> bool:
    return (
        scene.source == "nuscenes"
        and bool(scene.attributes.get("legacy_nuscenes_converter"))
        and scene.attributes.get("drivable_area_source") == "none"
    )


def _maybe_attach(scene: Scene, name: str, rep: ReadReport, ctx: ReadContext) -> Scene:
    """Global-frame nuScenes scenes get the GeoJSON drivable area (or a warning without one)."""
    if not _needs_nuscenes_area(scene):
        return scene
    if ctx.map_root is None:
        rep.add_warning(name, "no drivable area")
        return scene
    return attach_nuscenes_drivable_area(scene, ctx.map_root, ctx.options.nuscenes_margin)


class ScenarioNetReader:
    """ScenarioNet: a dataset directory (index pickles), loose pickles or one pickle."""

    format = "scenarionet"

    def detect(self, path: Path) -> Source | None:
        """An index file (its directory), a ``*.pkl`` file or a dataset directory."""
        if path.is_file():
            if path.name in INDEX_FILES:
                return Source("scenarionet", path.parent)
            if path.suffix == ".pkl":
                return Source("scenarionet-file", path)
            return None
        return Source("scenarionet", path) if is_scenarionet_dir(path) else None

    def list_units(self, source: Source) -> tuple[list[Unit], list[ListingSkip]]:
        """One unit per scenario pickle; missing and unindexed files are listing skips."""
        name = f"scenarionet:{source.path}"
        if source.format == "scenarionet-file":
            return [Unit(name, "scenarionet", str(source.path), (str(source.path),))], []
        idx = index_scenarionet_dir(source.path)
        skips: list[ListingSkip] = [(name, "missing file", str(f)) for f in idx.missing]
        skips.extend((name, "not in dataset index", str(f)) for f in idx.unindexed)
        missing = set(idx.missing)
        units = [
            Unit(name, "scenarionet", str(f), (str(f),)) for f in idx.files if f not in missing
        ]
        return units, skips

    def read(
        self, path: Path, name: str, report: ReadReport, context: ReadContext
    ) -> Iterator[Scene]:
        """A pickle, or a directory streamed with the nuScenes drivable area attached."""
        ctx = context
        if path.is_file():
            yield from _read_one(
                lambda: _maybe_attach(
                    read_scenarionet_pickle(path, ctx.options.scenarionet), name, report, ctx
                ),
                path,
                name,
                report,
                ctx,
            )
            return
        # iter_scenarionet_dir counts into a private report so that the attach step can still
        # turn a read scene into a skip; merge its skips under our source name.
        inner = ReadReport()
        for scene in iter_scenarionet_dir(
            path, ctx.options.scenarionet, report=inner, on_error=ctx.on_error
        ):
            try:
                scene = _maybe_attach(scene, name, report, ctx)
            except (KeyError, FileNotFoundError, DataFormatError) as exc:
                if ctx.on_error == "raise":
                    raise
                report.add_skip(name, "no drivable area", scene.attributes["path"], str(exc))
                continue
            report.add_read(name, scene.attributes.get("repairs"))
            yield scene
        for c in inner.sources.values():
            report.counts(name).skipped.update(c.skipped)
        report.skipped_items.extend((name, p, msg) for _, p, msg in inner.skipped_items)


@dataclass(frozen=True)
class OneSceneReader:
    """A format whose every source is one unit and one scene (Argoverse 2 scenarios, logs).

    Attributes:
        format: the unit format.
        matches: whether a path (file or directory) is a source of this format.
        load: reads the scene of a source (raising ``DataFormatError`` on bad data).
    """

    format: str
    matches: Callable[[Path], bool]
    load: Callable[[Path, ReadContext], Scene]

    def detect(self, path: Path) -> Source | None:
        """``path`` itself when it matches."""
        return Source(self.format, path) if self.matches(path) else None

    def list_units(self, source: Source) -> tuple[list[Unit], list[ListingSkip]]:
        """The source is one unit; every file under it enters the cache key."""
        path = source.path
        return [Unit(f"{self.format}:{path}", self.format, str(path), files_under(path))], []

    def read(
        self, path: Path, name: str, report: ReadReport, context: ReadContext
    ) -> Iterator[Scene]:
        """The one scene, counted as read or skipped."""
        yield from _read_one(lambda: self.load(path, context), path, name, report, context)


def _is_av2_scenario(path: Path) -> bool:
    if path.is_file():
        return path.suffix == ".parquet" and path.name.startswith("scenario_")
    return is_av2_scenario_dir(path)


def _load_av2_scenario(path: Path, ctx: ReadContext) -> Scene:
    return read_av2_scenario(path, ctx.options.av2_map, backend=ctx.options.av2_backend)


def _load_av2_log(path: Path, ctx: ReadContext) -> Scene:
    return read_av2_log(path, ctx.options.av2_map, backend=ctx.options.av2_backend)


def _parse_synthetic(spec: str) -> tuple[int, int]:
    """``"synthetic:N[:SEED]"`` or ``"N[:SEED]"`` -> (N, SEED)."""
    body = spec.removeprefix("synthetic").lstrip(":")
    parts = [p for p in body.split(":") if p]
    try:
        n = int(parts[0]) if parts else 64
        seed = int(parts[1]) if len(parts) > 1 else 0
    except ValueError as exc:
        raise ValueError(
            f"synthetic source {spec!r}: expected 'synthetic:N' or 'synthetic:N:SEED'"
        ) from exc
    if n < 0:
        raise ValueError(f"synthetic source {spec!r}: N must be >= 0")
    return n, seed


def is_synthetic_spec(source: str | os.PathLike[str]) -> bool:
    """True for ``"synthetic"`` / ``"synthetic:N[:SEED]"`` source specifications."""
    s = str(source)
    return s == "synthetic" or s.startswith("synthetic:")


class SyntheticReader:
    """Generated scenes: ``"synthetic:N[:SEED]"`` is ``N`` units, one scene seed each."""

    format = "synthetic"

    def detect(self, path: Path) -> Source | None:
        """Never: a specification is not found under a path (see :func:`is_synthetic_spec`)."""
        return None

    def list_units(self, source: Source) -> tuple[list[Unit], list[ListingSkip]]:
        """``N`` seeds drawn from ``SEED``, named ``"synthetic:N:SEED"``.

        Raises:
            ValueError: for a malformed specification.
        """
        n, seed = _parse_synthetic(str(source.path))
        seeds: list[int] = (
            np.random.SeedSequence(seed).generate_state(n, dtype=np.uint32).tolist() if n else []
        )
        name = f"synthetic:{n}:{seed}"
        return [Unit(name, "synthetic", str(k)) for k in seeds], []

    def read(
        self, path: Path, name: str, report: ReadReport, context: ReadContext
    ) -> Iterator[Scene]:
        """The scene of the seed ``path``."""
        scene = generate_scene(int(str(path)), context.options.synthetic)
        report.add_read(name)
        yield scene


#: Unit format -> its reader, in detection order.
READERS: dict[str, Reader] = {
    r.format: r
    for r in (
        ScenarioNetReader(),
        OneSceneReader("av2-log", lambda p: p.is_dir() and is_av2_log_dir(p), _load_av2_log),
        OneSceneReader("av2", _is_av2_scenario, _load_av2_scenario),
        SyntheticReader(),
    )
}


def reader_for(format: str) -> Reader:
    """The reader of a unit or source format (``"scenarionet-file"`` is ScenarioNet's).

    Raises:
        ValueError: for a format without a reader.
    """
    reader = READERS.get(format.removesuffix("-file"))
    if reader is None:
        raise ValueError(f"format: unknown {format!r}")
    return reader


def forced_sources(
    path: Path, format: SourceFormat, detect_maps: Callable[[Path], list[Source]]
) -> list[Source]:
    """The sources to read when the user forces ``format`` on ``path`` (not ``"auto"``).

    ``"nuscenes-mini"`` is ScenarioNet with the nuScenes map directories found by
    ``detect_maps`` (an empty-returning callable when the map root is known).

    Raises:
        ValueError: for ``"auto"`` or an unknown format.
    """
    if format in ("scenarionet", "nuscenes-mini"):
        found = [Source("scenarionet-file" if path.is_file() else "scenarionet", path)]
        if format == "nuscenes-mini":
            found += [s for s in detect_maps(path) if s.format == "nuscenes-map"]
        return found
    if format in ("av2", "av2-log", "synthetic"):
        return [Source(format, path)]
    raise ValueError(f"format: unknown {format!r}")
