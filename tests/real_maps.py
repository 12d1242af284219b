"""Minimal, reader-independent loading of the real drivable areas, for oracle tests.

Deliberately does not use :mod:`ontrack.data`: the geometry is checked against shapely on maps
read straight from the files.
"""

from __future__ import annotations

import functools
import glob
import json
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Polygon, shape
from shapely.geometry.base import BaseGeometry


@dataclass(frozen=True)
class RealArea:
    """One drivable area: rings (even-odd) or shapely geometry, and points of interest."""

    name: str
    rings: list[np.ndarray]
    geometry: BaseGeometry
    targets: np.ndarray  # (K, 2) positions around which to sample query points


def nuscenes_sample_files(root: Path) -> list[Path]:
    files = glob.glob(str(root / "nuscenes-prediction-samples" / "nuscenes_*" / "*.pkl"))
    return sorted(Path(f) for f in files if "dataset_" not in Path(f).name)


def load_nuscenes_sample(path: Path) -> dict:
    with open(path, "rb") as handle:
        return pickle.load(handle)


def nuscenes_sample_rings(path: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """Boundary rings of one prediction sample and the target's current position ``(1, 2)``."""
    data = load_nuscenes_sample(path)
    rings = [
        np.asarray(f["polyline"], dtype=np.float64)[:, :2]
        for key, f in data["map_features"].items()
        if key.startswith("boundary")
    ]
    track = next(iter(data["metadata"]["tracks_to_predict"].values()))["track_id"]
    state = data["tracks"][track]["state"]
    current = data["length"] - 61
    targets = np.asarray(state["position"])[current : current + 1, :2]
    return rings, targets


def nuscenes_sample_area(path: Path) -> RealArea:
    """Boundary rings of one prediction sample; the target's current position as target."""
    rings, targets = nuscenes_sample_rings(path)
    fill = functools.reduce(shapely.symmetric_difference, [Polygon(r).buffer(0) for r in rings])
    return RealArea(path.stem, rings, fill, targets)


def nuscenes_geojson_areas(root: Path) -> list[RealArea]:
    """The three devkit drivable-area maps; targets are sampled boundary vertices."""
    areas = []
    rng = np.random.default_rng(0)
    for path in sorted((root / "nuscenes-drivable-area").glob("*.json")):
        geometry = shape(json.loads(path.read_text())).buffer(0)
        vertices = shapely.get_coordinates(geometry.boundary)
        targets = vertices[rng.choice(len(vertices), size=8, replace=False)]
        areas.append(RealArea(path.stem, [], geometry, targets))
    return areas


def av2_areas(root: Path) -> list[RealArea]:
    """Drivable areas (unioned) of the Argoverse 2 scenario and logs."""
    areas = []
    rng = np.random.default_rng(1)
    for path in sorted((root / "argoverse2").rglob("log_map_archive_*.json")):
        data = json.loads(path.read_text())
        polygons = []
        for area in data["drivable_areas"].values():
            xy = np.array([[p["x"], p["y"]] for p in area["area_boundary"]])
            polygons.append(Polygon(xy).buffer(0))
        geometry = shapely.unary_union(polygons)
        vertices = shapely.get_coordinates(geometry.boundary)
        targets = vertices[rng.choice(len(vertices), size=8, replace=False)]
        areas.append(RealArea(path.parent.name[:12], [], geometry, targets))
    return areas
