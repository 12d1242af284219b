"""Every sample of every real source is bit for bit the sample of the plain array crops.

The fast crops (chunk boxes, numba kernels, polylines resampled only near the samples) must
cut exactly what the straightforward version cuts: here that version, the previous
implementation of the crops (whole-scene numpy expressions and the boundary container's own
``crop``/``to_agent_frame``), stands in for them inside ``extract_samples``, with every map
polyline of the scene resampled, and both runs must agree in every field of every sample.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from ontrack.data.batch import MAP_COVERAGE_DISTANCE
from ontrack.data.cache.units import list_units, read_unit
from ontrack.data.readers.registry import ReaderOptions
from ontrack.data.samples import (
    AgentSample,
    SampleConfig,
    SceneContext,
    extract_samples,
    map_context,
)
from ontrack.data.samples import extract as extract_module
from ontrack.geometry.frames import rotate, wrap_angle
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.queries import signed_distance

SOURCES = {
    "argoverse2": None,
    "nuscenes-prediction-samples": None,
    "nuscenes-mini-scenes": "nuscenes-drivable-area",
    "waymo-scenarionet": None,
}


def _runs(index: np.ndarray, ids: np.ndarray) -> np.ndarray:
    if len(index) == 0:
        return np.zeros(0, dtype=np.int64)
    brk = np.ones(len(index), dtype=bool)
    brk[1:] = (np.diff(index) != 1) | (ids[1:] != ids[:-1])
    return np.cumsum(brk) - 1


def plain_crop_polylines(
    ctx: SceneContext, origin: np.ndarray, yaw: float, cfg: SampleConfig
) -> tuple[np.ndarray, ...]:
    lcount, spts = cfg.max_polylines, cfg.polyline_points
    pos = np.zeros((lcount, spts, 2), dtype=np.float32)
    direc = np.zeros((lcount, spts, 2), dtype=np.float32)
    ptype = np.zeros(lcount, dtype=np.int64)
    valid = np.zeros((lcount, spts), dtype=bool)
    if len(ctx.poly_xy) == 0:
        return pos, direc, ptype, valid
    half = cfg.polyline_window_half_size
    centre = origin + cfg.polyline_window_ahead * np.array([math.cos(yaw), math.sin(yaw)])
    d = ctx.poly_xy - centre
    near = np.flatnonzero((d[:, 0] ** 2 + d[:, 1] ** 2) <= 2.0 * half * half + 1e-9)
    local = rotate(ctx.poly_xy[near] - origin, yaw)
    inside = (np.abs(local[:, 0] - cfg.polyline_window_ahead) <= half) & (
        np.abs(local[:, 1]) <= half
    )
    idx = near[inside]
    if len(idx) == 0:
        return pos, direc, ptype, valid
    local = local[inside]
    run = _runs(idx, ctx.poly_id[idx])
    starts = np.flatnonzero(np.concatenate([[True], run[1:] != run[:-1]]))
    offset = np.arange(len(idx)) - starts[run]
    piece_key = np.concatenate([[True], (run[1:] != run[:-1]) | (offset[1:] % spts == 0)])
    piece = np.cumsum(piece_key) - 1
    slot = offset % spts
    dist = np.hypot(local[:, 0], local[:, 1])
    piece_starts = np.flatnonzero(piece_key)
    piece_dist = np.minimum.reduceat(dist, piece_starts)
    order = np.argsort(piece_dist, kind="stable")[:lcount]
    rank = np.full(len(piece_starts), -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    r = rank[piece]
    sel = r >= 0
    pos[r[sel], slot[sel]] = local[sel]
    direc[r[sel], slot[sel]] = rotate(ctx.poly_dir[idx[sel]], yaw)
    valid[r[sel], slot[sel]] = True
    ptype[r[sel]] = ctx.poly_type[idx[sel]]
    return pos, direc, ptype, valid


def plain_crop_centerlines(
    ctx: SceneContext, origin: np.ndarray, yaw: float, radius: float
) -> tuple[np.ndarray, ...]:
    d = ctx.centerline_xy - origin
    idx = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) <= radius)
    xy = rotate(d[idx], yaw).astype(np.float32)
    heading = wrap_angle(ctx.centerline_yaw[idx] - yaw).astype(np.float32)
    return xy, heading, _runs(idx, ctx.centerline_id[idx]).astype(np.int64)


def plain_crop_area_edges(
    ctx: SceneContext, origin: np.ndarray, yaw: float, radius: float
) -> np.ndarray:
    if ctx.area is None:
        return np.zeros((0, 4, 2), dtype=np.float32)
    o = torch.as_tensor(origin, dtype=torch.float64).reshape(1, 2)
    y = torch.as_tensor([yaw], dtype=torch.float64)
    return ctx.area.crop(o, radius).to_agent_frame(o, y).edge_arrays(0).astype(np.float32)


def _distance_to_segments(start: np.ndarray, end: np.ndarray) -> float:
    if len(start) == 0:
        return math.inf
    ab = end - start
    length_sq = (ab * ab).sum(1)
    t = np.clip(-(start * ab).sum(1) / np.where(length_sq > 0, length_sq, 1.0), 0.0, 1.0)
    return float(np.hypot(*(start + t[:, None] * ab).T).min())


def plain_has_map_coverage(
    area_edges: np.ndarray,
    points: np.ndarray,
    polyline: np.ndarray,
    distance: float = MAP_COVERAGE_DISTANCE,
) -> bool:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0 or len(area_edges) == 0:
        return False
    joined = polyline[1:] == polyline[:-1]
    to_lane = min(
        float(np.hypot(points[:, 0], points[:, 1]).min()),
        _distance_to_segments(points[:-1][joined], points[1:][joined]),
    )
    if to_lane > distance:
        return False
    edges = np.asarray(area_edges, dtype=np.float64)
    if _distance_to_segments(edges[:, 0], edges[:, 1]) <= distance:
        return True
    boundary = OrientedBoundary.from_edge_arrays([edges], dtype=torch.float64)
    return bool(signed_distance(torch.zeros(1, 1, 2, dtype=torch.float64), boundary).item() < 0)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return (
            isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return bool(a == b)


def _differences(fast: list[AgentSample], plain: list[AgentSample]) -> list[str]:
    assert [s.sample_id for s in fast] == [s.sample_id for s in plain]
    return [
        f"{a.sample_id}: {f.name}"
        for a, b in zip(fast, plain, strict=True)
        for f in dataclasses.fields(AgentSample)
        if not _same(getattr(a, f.name), getattr(b, f.name))
    ]


@pytest.mark.usefixtures("single_thread")  # as in a prepare worker
@pytest.mark.parametrize("source", sorted(SOURCES))
def test_fast_crops_cut_exactly_the_plain_samples(
    source: str, sample_data: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = SOURCES[source]
    options = ReaderOptions(nuscenes_map_root=str(sample_data / root) if root else None)
    units, _, map_root = list_units(sample_data / source, "auto", options)
    scenes = [scene for unit in units for scene in read_unit(unit, options, map_root)[0]]
    config = SampleConfig()
    fast = [s for scene in scenes for s in extract_samples(scene, config)[0]]

    with monkeypatch.context() as m:
        m.setattr(map_context, "_polyline_box", lambda *_: None)  # resample every polyline
        m.setattr(extract_module, "crop_polylines", plain_crop_polylines)
        m.setattr(extract_module, "crop_centerlines", plain_crop_centerlines)
        m.setattr(extract_module, "crop_area_edges", plain_crop_area_edges)
        m.setattr(extract_module, "has_map_coverage", plain_has_map_coverage)
        plain = [s for scene in scenes for s in extract_samples(scene, config)[0]]

    assert len(fast) >= 16, f"{source}: only {len(fast)} samples to compare"
    assert _differences(fast, plain) == []
    # the comparison covers both map-coverage outcomes and pieces cut at window edges
    assert any(s.polyline_valid.any() for s in fast)
    if source == "argoverse2":
        assert {s.extras["map_coverage"] for s in fast} == {True, False}
