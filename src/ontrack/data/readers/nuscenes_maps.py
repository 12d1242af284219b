"""nuScenes drivable area: GeoJSON (or devkit) loading, cropping, and attaching it to scenes.

The nuScenes map expansion stores the drivable area as polygons in global map metres. The
sample data carries it as one GeoJSON MultiPolygon per map (``<key>_drivable_area.json``, with
``key`` in ``boston``, ``onenorth``, ``holland_village``, ``queenstown``); its raw polygons
are not valid (self-touching rings) so they are repaired with ``buffer(0)``.

Whole nuScenes scenes converted by the older ScenarioNet converter are in the same global frame,
but their ``boundary_*`` rings were built from road segments and blocks, not from the drivable
area layer; :func:`read_nuscenes_scene` therefore ignores those rings and attaches the GeoJSON
drivable area cropped around the scene.

Cropping note: cropping adds artificial edges along the crop border, so points close to the
border get a wrong (too small) distance to the road edge. Crop with a margin that is larger than
any distance you will query (the default 100 m around all valid track positions is ample for 6 s
predictions).
"""

from __future__ import annotations

import functools
import importlib
import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely
import shapely.geometry
from numpy.typing import ArrayLike
from shapely.geometry.base import BaseGeometry

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._files import load_json
from ontrack.data.readers._rings import rings_from_geometry
from ontrack.data.readers.report import ReadReport
from ontrack.data.readers.scenarionet import (
    ScenarioNetOptions,
    discover_scenarionet_dirs,
    iter_scenarionet_dir,
    read_scenarionet_pickle,
    with_drivable_rings,
)
from ontrack.data.scene import FloatArray, Scene

__all__ = [
    "NUSCENES_MAP_KEYS",
    "SOURCE_NAME",
    "attach_nuscenes_drivable_area",
    "crop_region",
    "drivable_area_file",
    "drivable_rings_around",
    "iter_nuscenes_scenes",
    "load_devkit_drivable_area",
    "load_drivable_area_geojson",
    "load_nuscenes_drivable_area",
    "nuscenes_map_key",
    "read_nuscenes_scene",
]

#: Key of this reader in a :class:`~ontrack.data.readers.report.ReadReport`.
SOURCE_NAME = "nuscenes-scenes"

#: nuScenes map names (as in ``metadata['map']`` / the devkit) -> GeoJSON file key.
NUSCENES_MAP_KEYS = {
    "boston-seaport": "boston",
    "singapore-onenorth": "onenorth",
    "singapore-hollandvillage": "holland_village",
    "singapore-queenstown": "queenstown",
}


def nuscenes_map_key(map_name: str) -> str:
    """GeoJSON file key of a nuScenes map.

    Args:
        map_name: a devkit map name (``"boston-seaport"``) or already a key (``"boston"``).

    Returns:
        The key, e.g. ``"boston"``.

    Raises:
        KeyError: for an unknown map.
    """
    if map_name in NUSCENES_MAP_KEYS:
        return NUSCENES_MAP_KEYS[map_name]
    if map_name in NUSCENES_MAP_KEYS.values():
        return map_name
    raise KeyError(f"unknown nuScenes map {map_name!r}; known: {sorted(NUSCENES_MAP_KEYS)}")


def drivable_area_file(map_root: str | os.PathLike[str], map_name: str) -> Path:
    """Path of the GeoJSON drivable area of ``map_name`` under ``map_root``.

    Args:
        map_root: directory holding ``<key>_drivable_area.json`` files.
        map_name: nuScenes map name or key.

    Returns:
        The file path.

    Raises:
        FileNotFoundError: if it does not exist.
    """
    path = Path(map_root) / f"{nuscenes_map_key(map_name)}_drivable_area.json"
    if not path.is_file():
        raise FileNotFoundError(f"no drivable-area GeoJSON for map {map_name!r}: {path}")
    return path


@functools.lru_cache(maxsize=8)
def _load_geojson_cached(path: str, mtime_ns: int) -> BaseGeometry:
    p = Path(path)
    obj: Any = load_json(p)
    if isinstance(obj, dict) and obj.get("type") == "Feature":
        obj = obj.get("geometry")
    if isinstance(obj, dict) and obj.get("type") == "FeatureCollection":
        feats = obj.get("features") or []
        geoms = [shapely.geometry.shape(f["geometry"]) for f in feats if f.get("geometry")]
        geom = shapely.unary_union([g.buffer(0) for g in geoms])
    else:
        if not isinstance(obj, dict) or "coordinates" not in obj:
            got = type(obj).__name__ if not isinstance(obj, dict) else f"keys {sorted(obj)}"
            raise DataFormatError(p, "coordinates", "a GeoJSON (Multi)Polygon", got)
        try:
            geom = shapely.geometry.shape(obj).buffer(0)
        except Exception as exc:
            raise DataFormatError(
                p, "coordinates", "GeoJSON polygon coordinates", f"{type(exc).__name__}: {exc}"
            ) from exc
    if geom.is_empty or geom.geom_type not in ("Polygon", "MultiPolygon"):
        raise DataFormatError(p, "type", "a non-empty (Multi)Polygon", geom.geom_type)
    return geom


def load_drivable_area_geojson(path: str | os.PathLike[str]) -> BaseGeometry:
    """Load a GeoJSON drivable area as a valid shapely geometry.

    Accepts a bare geometry (``{"type": "MultiPolygon", "coordinates": ...}``), a Feature or a
    FeatureCollection. The geometry is repaired with ``buffer(0)`` (the nuScenes polygons are
    self-touching as stored). Results are cached per file and modification time.

    Args:
        path: the ``.json`` file.

    Returns:
        A valid Polygon or MultiPolygon in the file's coordinates (nuScenes: global map metres).

    Raises:
        FileNotFoundError: if the file does not exist.
        DataFormatError: if it is not valid JSON or not a polygonal GeoJSON geometry.
    """
    p = Path(path).resolve()
    return _load_geojson_cached(str(p), p.stat().st_mtime_ns)


def load_devkit_drivable_area(dataroot: str | os.PathLike[str], map_name: str) -> BaseGeometry:
    """Load a drivable area through the nuScenes devkit (optional dependency).

    Unions the polygons of all ``drivable_area`` records of the devkit's ``NuScenesMap``.

    Args:
        dataroot: the nuScenes data root (containing ``maps/expansion/<map_name>.json``).
        map_name: devkit map name, e.g. ``"boston-seaport"``.

    Returns:
        A valid (Multi)Polygon in global map metres.

    Raises:
        ImportError: if ``nuscenes-devkit`` is not installed.
    """
    try:
        map_api = importlib.import_module("nuscenes.map_expansion.map_api")
    except ImportError as exc:  # pragma: no cover - exercised only where the devkit is absent
        raise ImportError(
            "load_devkit_drivable_area needs the optional 'nuscenes-devkit' package "
            "(pip install nuscenes-devkit; note it pins numpy<2 and shapely~=2.0). Without it, "
            "use load_drivable_area_geojson on an exported <map>_drivable_area.json."
        ) from exc
    nusc_map = map_api.NuScenesMap(dataroot=str(dataroot), map_name=map_name)
    polys = []
    for record in nusc_map.drivable_area:
        for token in record["polygon_tokens"]:
            polys.append(nusc_map.extract_polygon(token).buffer(0))
    return shapely.unary_union(polys).buffer(0)


def load_nuscenes_drivable_area(
    map_name: str,
    map_root: str | os.PathLike[str],
    backend: Literal["geojson", "devkit"] = "geojson",
) -> BaseGeometry:
    """Load the drivable area of a nuScenes map from GeoJSON files or the devkit.

    Args:
        map_name: nuScenes map name or key.
        map_root: the GeoJSON directory (``backend="geojson"``) or the nuScenes data root
            (``backend="devkit"``).
        backend: which loader to use.

    Returns:
        A valid (Multi)Polygon in global map metres.
    """
    if backend == "devkit":
        full = {v: k for k, v in NUSCENES_MAP_KEYS.items()}.get(map_name, map_name)
        return load_devkit_drivable_area(map_root, full)
    return load_drivable_area_geojson(drivable_area_file(map_root, map_name))


def crop_region(
    points: ArrayLike, margin: float = 100.0, radius: float | None = None
) -> BaseGeometry:
    """Region around points to crop a map to.

    Args:
        points: ``(N, 2)`` points (at least one).
        margin: with ``radius=None``, the region is the axis-aligned bounding box of the points
            grown by ``margin`` metres on every side.
        radius: if given, the region is instead the union of discs of this radius around the
            points (use a single centre point for a plain radius crop).

    Returns:
        A shapely polygon.

    Raises:
        ValueError: for an empty point set.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise ValueError("crop_region needs at least one finite point")
    if radius is not None:
        # Discs around a 1 m-rounded subset: the union is the same to within 1 m, much cheaper.
        uniq = np.unique(np.round(pts), axis=0)
        return shapely.MultiPoint(uniq).buffer(radius, quad_segs=16)
    lo = pts.min(axis=0) - margin
    hi = pts.max(axis=0) + margin
    return shapely.box(lo[0], lo[1], hi[0], hi[1])


def drivable_rings_around(
    geom: BaseGeometry,
    points: ArrayLike,
    margin: float = 100.0,
    radius: float | None = None,
) -> tuple[tuple[FloatArray, ...], BaseGeometry]:
    """Crop a drivable area around points and return its rings.

    Args:
        geom: the drivable area (valid (Multi)Polygon).
        points: ``(N, 2)`` points in the same frame.
        margin: bounding-box margin, see :func:`crop_region`.
        radius: disc radius, see :func:`crop_region`.

    Returns:
        ``(rings, cropped)``: the open rings (exteriors counter-clockwise, holes clockwise) whose
        even-odd fill is ``cropped``, and the cropped geometry itself.
    """
    cropped = geom.intersection(crop_region(points, margin=margin, radius=radius))
    return rings_from_geometry(cropped), cropped


def _scene_points(scene: Scene) -> FloatArray:
    return np.asarray(scene.tracks.position[scene.tracks.valid], dtype=np.float64)


def attach_nuscenes_drivable_area(
    scene: Scene,
    map_root: str | os.PathLike[str],
    margin: float = 100.0,
    backend: Literal["geojson", "devkit"] = "geojson",
) -> Scene:
    """Replace a global-frame nuScenes scene's drivable rings by the map's drivable area.

    The area of ``scene.map_name`` is cropped to the bounding box of all valid track positions
    grown by ``margin`` metres.

    Args:
        scene: a scene in global nuScenes map coordinates.
        map_root: GeoJSON directory (or nuScenes data root for ``backend="devkit"``).
        margin: crop margin in metres.
        backend: ``"geojson"`` or ``"devkit"``.

    Returns:
        A new scene with ``attributes["drivable_area_source"] = "nuscenes-<backend>"`` and the
        crop bounds in ``attributes["drivable_area_crop_bounds"]``.

    Raises:
        KeyError: unknown map name.
        FileNotFoundError: no GeoJSON for the map.
        DataFormatError: bad GeoJSON.
    """
    geom = load_nuscenes_drivable_area(scene.map_name, map_root, backend=backend)
    pts = _scene_points(scene)
    rings, cropped = drivable_rings_around(geom, pts, margin=margin)
    out = with_drivable_rings(scene, rings, source=f"nuscenes-{backend}")
    attrs = dict(out.attributes)
    attrs["drivable_area_crop_bounds"] = tuple(float(b) for b in crop_region(pts, margin).bounds)
    attrs["drivable_area_crop_area_m2"] = float(cropped.area)
    return replace(out, attributes=attrs)


def read_nuscenes_scene(
    path: str | os.PathLike[str],
    map_root: str | os.PathLike[str],
    margin: float = 100.0,
    options: ScenarioNetOptions | None = None,
    backend: Literal["geojson", "devkit"] = "geojson",
) -> Scene:
    """Read a whole nuScenes scene (ScenarioNet pickle, global frame) with its drivable area.

    The ScenarioNet ``boundary_*`` rings are ignored (``use_boundary_rings=False`` is forced); the
    drivable area of the scene's map (``metadata['map']``) is loaded from ``map_root`` and cropped
    to the bounding box of all valid track positions grown by ``margin`` metres.

    Args:
        path: the scenario ``.pkl``.
        map_root: GeoJSON directory (or nuScenes data root for ``backend="devkit"``).
        margin: crop margin in metres.
        options: further ScenarioNet options (``use_boundary_rings`` and ``drivable_rings`` are
            overridden).
        backend: ``"geojson"`` or ``"devkit"``.

    Returns:
        The scene, ``attributes["drivable_area_source"] == "nuscenes-geojson"``.

    Raises:
        DataFormatError: bad pickle, or bad GeoJSON.
        FileNotFoundError: no GeoJSON for the scene's map.
    """
    opts = replace(options or ScenarioNetOptions(), use_boundary_rings=False, drivable_rings=None)
    scene = read_scenarionet_pickle(path, opts)
    return attach_nuscenes_drivable_area(scene, map_root, margin, backend)


def iter_nuscenes_scenes(
    root: str | os.PathLike[str],
    map_root: str | os.PathLike[str],
    margin: float = 100.0,
    options: ScenarioNetOptions | None = None,
    report: ReadReport | None = None,
    on_error: Literal["skip", "raise"] = "skip",
    backend: Literal["geojson", "devkit"] = "geojson",
) -> Iterator[Scene]:
    """Read every whole nuScenes scene under ``root`` with its drivable area attached.

    ``root`` may be one ScenarioNet directory or a tree of them (one per converter worker, each
    with its own partial index, or none): see
    :func:`~ontrack.data.readers.scenarionet.discover_scenarionet_dirs`.

    Args:
        root: directory tree of ScenarioNet pickles in global nuScenes coordinates.
        map_root: GeoJSON directory (or nuScenes data root for ``backend="devkit"``).
        margin: crop margin in metres.
        options: further ScenarioNet options.
        report: where to count scenes read / skipped (key :data:`SOURCE_NAME`).
        on_error: ``"skip"`` (count and continue) or ``"raise"``.
        backend: ``"geojson"`` or ``"devkit"``.

    Yields:
        Scenes.
    """
    rep = report if report is not None else ReadReport()
    opts = replace(options or ScenarioNetOptions(), use_boundary_rings=False, drivable_rings=None)
    for d in discover_scenarionet_dirs(root):
        for scene in iter_scenarionet_dir(
            d, opts, report=rep, on_error=on_error, source_name=SOURCE_NAME
        ):
            try:
                yield attach_nuscenes_drivable_area(scene, map_root, margin, backend)
            except (KeyError, FileNotFoundError, DataFormatError) as exc:
                if on_error == "raise":
                    raise
                # The scene itself was counted as read; move it to the skipped column.
                rep.counts(SOURCE_NAME).scenes -= 1
                rep.add_skip(SOURCE_NAME, "no drivable area", scene.attributes["path"], str(exc))
