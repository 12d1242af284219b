"""The map side of samples, per sample: a scene's world-frame map cut into the agent frame.

:func:`crop_polylines` (model-input polyline pieces), :func:`crop_centerlines` and
:func:`crop_area_edges` cut one sample's share of a
:class:`~ontrack.data.samples.map_context.SceneContext` (see the package docs of
:mod:`ontrack.data.samples` for the window rules); :func:`within_distance` is the
``max_future_centerline_distance`` test.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ontrack.data.samples import _crop_kernels
from ontrack.data.samples.chunk_boxes import REACH_MARGIN
from ontrack.data.samples.config import SampleConfig
from ontrack.data.samples.map_context import SceneContext
from ontrack.data.scene import BoolArray, Float32Array, FloatArray, IntArray
from ontrack.geometry.frames import agent_frame_transform, wrap_angle

__all__ = ["crop_area_edges", "crop_centerlines", "crop_polylines", "within_distance"]


def within_distance(query: FloatArray, points: FloatArray, limit: float) -> bool:
    """True if every ``query`` point ``(Q, 2)`` lies within ``limit`` of one of ``points``."""
    lo, hi = query.min(0) - limit, query.max(0) + limit
    near = points[np.all((points >= lo) & (points <= hi), axis=1)]
    if len(near) == 0:
        return False
    best = np.full(len(query), np.inf)
    for start in range(0, len(near), 4096):
        chunk = near[start : start + 4096]
        best = np.minimum(best, ((query[:, None, :] - chunk[None, :, :]) ** 2).sum(-1).min(1))
    return bool(best.max() <= limit * limit)


def crop_polylines(
    ctx: SceneContext, origin: FloatArray, yaw: float, cfg: SampleConfig
) -> tuple[Float32Array, Float32Array, IntArray, BoolArray]:
    """The model-input map pieces of one sample, in its agent frame.

    Returns:
        ``(position (L, S, 2), direction (L, S, 2), type (L,), valid (L, S))``: the
        ``max_polylines`` pieces of ``polyline_points`` points inside the sample's polyline
        window, nearest to ``origin`` first; unused slots zero and invalid.
    """
    lcount, spts = cfg.max_polylines, cfg.polyline_points
    pos = np.zeros((lcount, spts, 2), dtype=np.float32)
    direc = np.zeros((lcount, spts, 2), dtype=np.float32)
    ptype = np.zeros(lcount, dtype=np.int64)
    valid = np.zeros((lcount, spts), dtype=bool)
    if len(ctx.poly_xy) == 0:
        return pos, direc, ptype, valid
    half = cfg.polyline_window_half_size
    ahead = cfg.polyline_window_ahead
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
    centre = origin + ahead * np.array([cos_yaw, sin_yaw])
    rows = ctx.poly_boxes.rows_near(centre, math.sqrt(2.0) * half + REACH_MARGIN)
    # (the circle around the centre holds the square window: corners at half * sqrt(2))
    limit_sq = 2.0 * half * half + 1e-9
    idx, x, y = _crop_kernels.window_points(
        rows,
        ctx.poly_xy,
        float(centre[0]),
        float(centre[1]),
        limit_sq,
        float(origin[0]),
        float(origin[1]),
        cos_yaw,
        sin_yaw,
        ahead,
        half,
    )
    if len(idx) == 0:
        return pos, direc, ptype, valid
    piece, slot, piece_starts = _crop_kernels.split_pieces(idx, ctx.poly_id, spts)
    piece_dist = np.minimum.reduceat(np.hypot(x, y), piece_starts)
    order = np.argsort(piece_dist, kind="stable")[:lcount]
    rank = np.full(len(piece_starts), -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    _crop_kernels.fill_pieces(
        rank,
        piece,
        slot,
        idx,
        x,
        y,
        ctx.poly_dir,
        ctx.poly_type,
        cos_yaw,
        sin_yaw,
        pos,
        direc,
        ptype,
        valid,
    )
    return pos, direc, ptype, valid


def crop_centerlines(
    ctx: SceneContext, origin: FloatArray, yaw: float, radius: float
) -> tuple[Float32Array, Float32Array, IntArray]:
    """Centreline points within ``radius`` of ``origin``, in the agent frame.

    Returns:
        ``(points (C, 2), yaw (C,), polyline (C,))``: polyline ids are contiguous runs from 0
        (a new run where the source line changes or points were cut away).
    """
    rows = ctx.centerline_boxes.rows_near(origin, radius + REACH_MARGIN)
    dx, dy = _crop_kernels.offsets_from(rows, ctx.centerline_xy, float(origin[0]), float(origin[1]))
    inside = np.hypot(dx, dy) <= radius
    idx, xy, run = _crop_kernels.kept_points(
        rows, inside, dx, dy, ctx.centerline_id, math.cos(yaw), math.sin(yaw)
    )
    heading = wrap_angle(ctx.centerline_yaw[idx] - yaw).astype(np.float32)
    return xy, heading, run


def crop_area_edges(
    ctx: SceneContext, origin: FloatArray, yaw: float, radius: float
) -> Float32Array:
    """The ``(E, 4, 2)`` edge arrays of the map boundary cropped to ``radius``, agent frame.

    Empty when the scene has no map boundary (see
    :meth:`~ontrack.maps.boundary.OrientedBoundary.edge_arrays` for the rows).
    """
    if radius <= 0:
        raise ValueError(f"radius: expected a positive number, got {radius}")
    if ctx.area is None:
        return np.zeros((0, 4, 2), dtype=np.float32)
    # The rows OrientedBoundary.crop keeps (same arithmetic, on the candidate rows only) ...
    rows = ctx.edge_boxes.rows_near(origin, radius + REACH_MARGIN)
    kept = _crop_kernels.segments_within(
        rows,
        ctx.area_edges[:, 0],
        ctx.area_edges[:, 1],
        float(origin[0]),
        float(origin[1]),
        radius * radius,
    )
    if len(kept) == 0:
        return np.zeros((0, 4, 2), dtype=np.float32)
    # ... moved as OrientedBoundary.to_agent_frame moves them: the same rotation and shift, and
    # the same matmul (one call on the four (E, 2) arrays of the rows, stacked, as a (1, 4E, 2)
    # tensor: each row's product is its own), the shift added to the starts and ends only
    edges = ctx.area_edges[kept]
    o = torch.as_tensor(origin, dtype=torch.float64).reshape(1, 2)
    y = torch.as_tensor([yaw], dtype=torch.float64)
    rotation, translation = agent_frame_transform(o, y)
    rotated = torch.from_numpy(edges.reshape(1, -1, 2)) @ rotation.transpose(1, 2)
    moved = rotated.numpy().reshape(-1, 8)  # rows [start, end, start_normal, end_normal]
    moved[:, :4] += np.tile(translation.numpy()[0], 2)
    return moved.reshape(-1, 4, 2).astype(np.float32)
