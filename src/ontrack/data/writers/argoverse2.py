"""A :class:`~ontrack.data.scene.Scene` in the Argoverse 2 motion-forecasting layout.

Writes ``<folder>/scenario_<name>.parquet`` and ``<folder>/log_map_archive_<name>.json``, which
av2's ``load_argoverse_scenario_parquet`` and ``ArgoverseStaticMap.from_json`` load and
:mod:`ontrack.data.readers.argoverse2` reads back into the scene.

Scenario: one row per (track, valid step) with the columns of the challenge files (``map_id``
0, ``slice_id`` empty); ``observed`` is True up to the current step. The first target is the
focal track (``object_category`` 3), and no other track is scored (category at most 1), so
that the file holds exactly one sample. ``object_type`` is the source's own Argoverse type where
there is one, else ``vehicle``, ``pedestrian``, ``cyclist`` or ``unknown``. Times:
``start_timestamp`` / ``end_timestamp`` in nanoseconds from 0 (av2 spaces the steps evenly
between them). The scene id goes into ``scenario_id``; the sample ids and any export details
into the Parquet schema metadata (key :data:`METADATA_KEY`, which av2 ignores).

Map: the drivable area as ``drivable_areas`` polygons whose union is the scene's even-odd area
(Argoverse 2 polygons have no holes: a polygon with holes is cut into hole-free pieces by
vertical lines through its holes, which adds vertices where the cuts meet the rings), every
centreline as a lane segment (``centerline`` field; its boundaries are the centreline itself,
unpainted), every road line as an unpainted-centre ``BIKE`` segment whose two boundaries are
the line with its mark (so it reads back as a painted boundary and not as a centreline), and the
crosswalks as ``pedestrian_crossings`` (two 2-point edges whose concatenation is the ring; a
ring of other than four corners is written as its smallest enclosing rectangle). Road edges
have no Argoverse 2 form: a scene without drivable rings is refused.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from ontrack.data.scene import FloatArray, ObjectType, Scene

__all__ = ["METADATA_KEY", "hole_free_polygons", "write_av2_scenario"]

#: Parquet schema metadata key of the ontrack details (sample ids, export details).
METADATA_KEY = b"ontrack"

_AV2_TYPES = frozenset(
    {
        "vehicle",
        "pedestrian",
        "motorcyclist",
        "cyclist",
        "bus",
        "static",
        "background",
        "construction",
        "riderless_bicycle",
        "unknown",
    }
)
_FROM_COMMON = {
    ObjectType.VEHICLE.value: "vehicle",
    ObjectType.PEDESTRIAN.value: "pedestrian",
    ObjectType.CYCLIST.value: "cyclist",
}
_MARKS = frozenset(
    {
        "DASH_SOLID_YELLOW",
        "DASH_SOLID_WHITE",
        "DASHED_WHITE",
        "DASHED_YELLOW",
        "DOUBLE_SOLID_YELLOW",
        "DOUBLE_SOLID_WHITE",
        "DOUBLE_DASH_YELLOW",
        "DOUBLE_DASH_WHITE",
        "SOLID_YELLOW",
        "SOLID_WHITE",
        "SOLID_DASH_WHITE",
        "SOLID_DASH_YELLOW",
        "SOLID_BLUE",
    }
)


def _split(polygon: shapely.Polygon) -> list[shapely.Polygon]:
    """Hole-free pieces of ``polygon``, cut by a vertical line through a point of a hole."""
    if not polygon.interiors:
        return [polygon]
    from shapely.ops import split

    x = shapely.Polygon(polygon.interiors[0]).representative_point().x
    lo, hi = polygon.bounds[1] - 1.0, polygon.bounds[3] + 1.0
    pieces = split(polygon, shapely.LineString([(x, lo), (x, hi)]))
    out: list[shapely.Polygon] = []
    for piece in pieces.geoms:
        if isinstance(piece, shapely.Polygon) and piece.area > 0:
            out.extend(_split(piece))
    return out


def hole_free_polygons(rings: tuple[FloatArray, ...]) -> list[FloatArray]:
    """Exterior rings ``(N, 2)`` of hole-free polygons whose union is the even-odd fill of rings.

    The fill is built as the symmetric difference of the rings' polygons (even-odd parity).
    """
    area: Any = shapely.Polygon()
    for ring in rings:
        area = shapely.symmetric_difference(area, shapely.Polygon(np.asarray(ring)[:, :2]))
    polygons = [area] if isinstance(area, shapely.Polygon) else list(getattr(area, "geoms", []))
    out = []
    for poly in polygons:
        if not isinstance(poly, shapely.Polygon) or poly.is_empty:
            continue
        for piece in _split(poly):
            out.append(np.asarray(piece.exterior.coords, dtype=np.float64)[:-1])
    return out


def _points(xy: FloatArray) -> list[dict[str, float]]:
    return [{"x": float(p[0]), "y": float(p[1]), "z": 0.0} for p in np.asarray(xy)[:, :2]]


def _lane(lid: int, line: FloatArray, lane_type: str, intersection: bool, mark: str) -> Any:
    pts = _points(line)
    return {
        "centerline": pts,
        "id": lid,
        "is_intersection": intersection,
        "lane_type": lane_type,
        "left_lane_boundary": pts,
        "left_lane_mark_type": mark,
        "left_neighbor_id": None,
        "predecessors": [],
        "right_lane_boundary": pts,
        "right_lane_mark_type": mark,
        "right_neighbor_id": None,
        "successors": [],
    }


def _map_json(scene: Scene) -> dict[str, Any]:
    m = scene.map
    if not m.drivable_rings:
        raise ValueError(
            f"scene {scene.scenario_id}: no drivable area (road edges have no Argoverse 2 form); "
            "write it as ScenarioNet"
        )
    areas = {
        str(k): {"area_boundary": _points(ring), "id": k}
        for k, ring in enumerate(hole_free_polygons(m.drivable_rings), start=1)
    }
    lanes: dict[str, Any] = {}
    connector = np.asarray(m.centerline_is_connector, dtype=bool)
    for k, line in enumerate(m.centerlines):
        lid = 100000 + k
        is_conn = bool(connector[k]) if k < len(connector) else False
        lanes[str(lid)] = _lane(lid, line, "VEHICLE", is_conn, "NONE")
    for k, (line, kind) in enumerate(zip(m.road_lines, m.road_line_types, strict=False)):
        lid = 200000 + k
        lanes[str(lid)] = _lane(lid, line, "BIKE", False, kind if kind in _MARKS else "SOLID_WHITE")
    crossings = {}
    for k, ring in enumerate(m.crosswalks, start=300000):
        r = np.asarray(ring, dtype=np.float64)[:, :2]
        if len(r) != 4:  # av2 crossings have two 2-point edges: the ring's smallest rectangle
            rect = shapely.Polygon(r).minimum_rotated_rectangle
            r = np.asarray(rect.exterior.coords, dtype=np.float64)[:4]
        half = 2
        crossings[str(k)] = {"edge1": _points(r[:half]), "edge2": _points(r[half:][::-1]), "id": k}
    return {"drivable_areas": areas, "lane_segments": lanes, "pedestrian_crossings": crossings}


def _rows(scene: Scene) -> dict[str, Any]:
    tr = scene.tracks
    current = scene.current_index if scene.current_index is not None else tr.num_steps - 1
    targets = np.asarray(scene.target_indices, dtype=np.int64).tolist()
    if not targets:
        raise ValueError(f"scene {scene.scenario_id}: no target (the focal track is required)")
    focal = targets[0]
    raw = scene.attributes.get("raw_object_types") or ()
    categories = scene.attributes.get("track_category")
    track, step = np.nonzero(tr.valid)
    types = []
    for i in range(tr.num_agents):
        own = str(raw[i]) if i < len(raw) else ""
        types.append(
            own if own in _AV2_TYPES else _FROM_COMMON.get(str(tr.object_type[i]), "unknown")
        )
    category = np.zeros(tr.num_agents, dtype=np.int64)
    if categories is not None and len(categories) == tr.num_agents:
        category = np.minimum(np.asarray(categories, dtype=np.int64), 1)
    category[focal] = 3
    ts = np.asarray(scene.timestamps, dtype=np.float64)
    n = len(track)
    return {
        "observed": step <= current,
        "track_id": [str(tr.ids[i]) for i in track],
        "object_type": [types[i] for i in track],
        "object_category": category[track],
        "timestep": step.astype(np.int64),
        "position_x": tr.position[track, step, 0].astype(np.float64),
        "position_y": tr.position[track, step, 1].astype(np.float64),
        "heading": tr.heading[track, step].astype(np.float64),
        "velocity_x": tr.velocity[track, step, 0].astype(np.float64),
        "velocity_y": tr.velocity[track, step, 1].astype(np.float64),
        "scenario_id": [scene.scenario_id] * n,
        "start_timestamp": np.full(n, 0.0),
        "end_timestamp": np.full(n, float(round((ts[-1] - ts[0]) * 1e9))),
        "num_timestamps": np.full(n, tr.num_steps, dtype=np.int64),
        "focal_track_id": [str(tr.ids[focal])] * n,
        "city": [scene.map_name] * n,
        "map_id": np.zeros(n, dtype=np.uint64),
        "slice_id": [""] * n,
    }


def write_av2_scenario(
    scene: Scene,
    folder: str | os.PathLike[str],
    name: str | None = None,
    *,
    sample_ids: Mapping[int, str] | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``scene`` as an Argoverse 2 scenario directory (module docs).

    Args:
        scene: the scene (world frame); its first target becomes the focal track.
        folder: the directory to create (it must not exist).
        name: the file names' id (default: the scene id); ``scenario_id`` is the scene id.
        sample_ids: target track index -> the sample id its sample should have when read back.
        metadata: JSON-able details kept in the Parquet schema metadata.

    Returns:
        ``(parquet, map_json)``.

    Raises:
        FileExistsError: ``folder`` exists.
        ValueError: a scene without drivable rings or without a target.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ontrack.io import to_jsonable

    out = Path(folder)
    stem = name or scene.scenario_id
    rows = _rows(scene)
    map_json = _map_json(scene)
    out.mkdir(parents=True, exist_ok=False)
    ids = {str(scene.tracks.ids[i]): v for i, v in (sample_ids or {}).items()}
    details = {"sample_ids": ids, "details": dict(metadata or {})}
    table = pa.table(rows).replace_schema_metadata(
        {METADATA_KEY: json.dumps(to_jsonable(details), sort_keys=True).encode()}
    )
    parquet = out / f"scenario_{stem}.parquet"
    pq.write_table(table, parquet)
    map_path = out / f"log_map_archive_{stem}.json"
    map_path.write_text(json.dumps(map_json))
    return parquet, map_path
