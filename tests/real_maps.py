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
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon, shape
from shapely.geometry.base import BaseGeometry

#: Waymo map features that are road edges (oriented with the road on their left).
EDGE_TYPES = ("ROAD_EDGE_BOUNDARY", "ROAD_EDGE_MEDIAN")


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


def waymo_road_edges(scenario: dict[str, Any]) -> list[np.ndarray]:
    """The road-edge polylines of a raw Waymo ScenarioNet scenario dict, as stored."""
    return [
        np.asarray(f["polyline"], dtype=np.float64)[:, :2]
        for f in scenario["map_features"].values()
        if f["type"] in EDGE_TYPES
    ]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


def oracle_signed_distance(points: np.ndarray, polylines: list[np.ndarray]) -> np.ndarray:
    """Signed distance (negative = road, on the left) to oriented polylines, via shapely.

    Magnitude: shapely's distance to the nearest line. Sign: from the nearest line's nearest
    point: inside a segment, the side of that segment; at an interior vertex (or any vertex of
    a closed line), left of both adjacent segments at a left turn, left of either at a right
    turn; at a free end, the side of the end segment's line.
    """
    lines = [shapely.LineString(p) for p in polylines]
    tree = shapely.STRtree(lines)
    pts = shapely.points(points)
    nearest = tree.query_nearest(pts, all_matches=False)[1]
    out = np.zeros(len(points))
    for i, (p, k) in enumerate(zip(points, nearest, strict=True)):
        line = polylines[int(k)]
        closed = len(line) > 3 and np.array_equal(line[0], line[-1])
        seg_a, seg_b = line[:-1], line[1:]
        d = seg_b - seg_a
        t = np.clip(((p - seg_a) * d).sum(1) / (d * d).sum(1), 0.0, 1.0)
        dist = np.linalg.norm(seg_a + t[:, None] * d - p, axis=1)
        j = int(np.argmin(dist))
        if 0.0 < t[j] < 1.0:
            left = _cross(d[j], p - seg_a[j]) > 0
        else:
            v_index = j if t[j] == 0.0 else j + 1  # vertex index in line
            n = len(d)
            if closed:
                incoming, outgoing = d[(v_index - 1) % n], d[v_index % n]
            elif v_index == 0:
                incoming = outgoing = d[0]
            elif v_index == n:
                incoming = outgoing = d[n - 1]
            else:
                incoming, outgoing = d[v_index - 1], d[v_index]
            v = line[v_index % n] if closed else line[v_index]
            left_in = _cross(incoming, p - v) > 0
            left_out = _cross(outgoing, p - v) > 0
            turn_left = _cross(incoming, outgoing) > 0
            left = (left_in and left_out) if turn_left else (left_in or left_out)
        magnitude = shapely.distance(lines[int(k)], pts[i])
        out[i] = -magnitude if left else magnitude
    return out
