"""Attacked samples and batches: the whole scene bent by a warp of :mod:`ontrack.attack.warps`.

What is warped, and how (agent frame throughout; every field with ``x < border`` is unchanged):

- **Drivable area / road edges** (``AgentSample.area_edges``, ``AgentBatch.area``): every edge on
  which the warp bends straight lines (:func:`~ontrack.attack.warps.nonlinear_interval`) is cut
  into equal pieces of at most ``max_edge_length`` before its vertices are warped, so the warped
  boundary follows the bent road (a chord of a warped edge of length ``h`` lies within
  ``|f''| h^2 / 8``, about 2 mm at 0.5 m, of the exact warped curve). Edges where the warp is
  affine stay whole: an affine map keeps them exactly straight. The pseudo-normals are rebuilt
  from the warped pieces: at a vertex shared by two edges of the array (found by exact
  coordinates) from both warped neighbours, at an open end (a road-edge polyline's end, or an
  edge whose neighbour was cropped away) from the stored neighbour normal pushed through the
  warp's inverse-transpose Jacobian. Rings need not be closed and no ring order is assumed.
  ``max_edge_length=math.inf`` warps vertices only, like the paper's released code (long edges
  stay straight while the lanes bend: kept for comparison).
- **Centrelines**: every segment in the bent interval is cut to at most ``max_edge_length``
  (new points keep the yaw of the point that starts their segment), the points are warped and
  each yaw is pushed through the warp's Jacobian: the heading of the warped lane at that point.
- **Map polylines** (model input, already resampled every 0.5 m): points warped, unit directions
  pushed through the Jacobian and renormalised.
- **Agent histories**: positions warped; velocities and headings are the exact time derivative
  of the warped path by the chain rule (``v -> J(p) v``, heading vector likewise), so they stay
  as consistent with the warped positions as the recorded ones were with the recorded positions;
  the models' accelerations (finite differences of velocity) follow. Agents behind the border
  keep their recorded values bit for bit, and a power of 0 gives back the original sample.
- **Ground-truth future**: warped like every other point. It is a *plausible* future in the bent
  scene, not an observation: a car that drove the original road would follow the bent road
  roughly like this (the warp stretches steps by at most ``sqrt(1 + f'^2)``, < 5% for the
  paper's powers; it is not re-spaced unless ``speed_correction`` is on).
- **Speed correction** (off by default, as in the paper's released code; on in the original
  benchmark): the target's history is slowed down along its own path so that neither its
  recorded speed nor its step speed exceeds ``sqrt(mu g R_min)`` (:func:`~ontrack.attack.warps.
  speed_limit`), and its future is re-spaced along the warped path by the same factor (a slower
  car keeps driving slower). The factor is recorded per sample in ``extras["attack_speed_scale"]``
  (1.0 when no correction was needed).

Each attacked sample's ``extras`` also get ``attack_kind`` and ``attack_power``. ``origin`` and
``yaw`` are kept: world coordinates of an attacked sample are those of the bent scene.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple, TypeVar

import numpy as np
import torch
from torch import Tensor

from ontrack.attack import _kernels
from ontrack.attack.warps import (
    BORDER,
    KINDS,
    AttackVariant,
    _offset,
    nonlinear_interval,
    speed_limit,
)
from ontrack.data.batch import AgentBatch
from ontrack.data.samples import AgentSample, collate_samples
from ontrack.geometry.frames import wrap_angle
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines

__all__ = [
    "AttackedBatch",
    "attack_batch",
    "attack_sample",
]

_Boundary = TypeVar("_Boundary", bound=OrientedBoundary)

#: Seconds between history steps (10 Hz), for step speeds in the speed correction.
DEFAULT_DT = 0.1


class AttackedBatch(NamedTuple):
    """One attacked variant of a batch (unpacks as ``kind, power, batch``)."""

    kind: str
    power: float
    batch: AgentBatch

    @property
    def variant(self) -> AttackVariant:
        """The ``(kind, power)`` pair."""
        return AttackVariant(self.kind, self.power)


# ------------------------------------------------------------------------------ helpers


def _slope(x: Tensor, kind: str, power: float, border: float) -> Tensor:
    return _offset(x - border, kind, power, 1)


def _warp_xy(points: Tensor, kind: str, power: float, border: float) -> Tensor:
    """``(..., 2)`` warp without argument checks (the internal fast path)."""
    x, y = points[..., 0], points[..., 1]
    f = _offset(x - border, kind, power, 0)
    return torch.stack([x, torch.where(x < border, y, y + f)], -1)


def _push(points: Tensor, vectors: Tensor, slope: Tensor, border: float) -> Tensor:
    """Tangent vectors through the Jacobian, unchanged below the border."""
    dx, dy = vectors[..., 0], vectors[..., 1]
    return torch.stack([dx, torch.where(points[..., 0] < border, dy, dy + slope * dx)], -1)


def _unit(v: Tensor) -> Tensor:
    n = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    out: Tensor = v / n.clamp_min(torch.finfo(v.dtype).tiny)
    return out


def _right_normal(direction: Tensor) -> Tensor:
    """Outward normal of an edge with the road on its left: the right of its direction."""
    u = _unit(direction)
    return torch.stack([u[..., 1], -u[..., 0]], -1)


def _scatter_padded(index: Tensor, values: Tensor, mask: Tensor) -> Tensor:
    """Place ``values`` ``(S, ...)`` at the flat rows ``index`` of a zero ``(*mask.shape, ...)``."""
    out = values.new_zeros((mask.numel(), *values.shape[1:]))
    out[index] = values
    return out.reshape(*mask.shape, *values.shape[1:])


def _pieces(
    start: np.ndarray, end: np.ndarray, cut: np.ndarray, kind: str, border: float, longest: float
) -> np.ndarray:
    """Equal pieces per segment: enough for ``longest`` where ``cut`` and the warp bends it."""
    if math.isinf(longest) or len(start) == 0:
        return np.ones(len(start), dtype=np.int64)
    lo, hi = nonlinear_interval(kind, border)
    x0, x1 = start[:, 0], end[:, 0]
    bent = cut & (np.maximum(x0, x1) > lo) & (np.minimum(x0, x1) < hi)
    length = np.hypot(*(end.astype(np.float64) - start).T)
    n = np.maximum(np.ceil(length / longest), 1).astype(np.int64)
    return np.where(bent, n, 1)


def _right_normal_np(direction: np.ndarray) -> np.ndarray:
    d = direction.astype(np.float64)
    n = np.hypot(d[:, 0], d[:, 1])[:, None]
    u = d / np.maximum(n, np.finfo(np.float64).tiny)
    return np.stack([u[:, 1], -u[:, 0]], 1)


def _numpy(t: Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


# ------------------------------------------------------------------------------ area plan


@dataclass(frozen=True)
class _EdgeTopology:
    """The real edges of a batch's boundary, flattened, with their neighbours (any variant).

    Built once per batch with numpy on the CPU (whatever the batch's device).
    """

    batch: int
    scene: np.ndarray  # (K,) scene of each edge
    start: np.ndarray  # (K, 2), the boundary's dtype
    end: np.ndarray
    start_normal: np.ndarray
    end_normal: np.ndarray
    prev: np.ndarray  # (K,) index of the edge ending at this edge's start, -1 if none is known
    next: np.ndarray  # (K,) index of the edge starting at this edge's end, -1 if none is known
    start_residual: np.ndarray  # (K, 2) float64 stored start pseudo-normal minus own normal
    end_residual: np.ndarray

    @classmethod
    def build(cls, area: OrientedBoundary) -> _EdgeTopology:
        scene, index = np.nonzero(_numpy(area.mask))
        start, end = _numpy(area.start)[scene, index], _numpy(area.end)[scene, index]
        start_normal = _numpy(area.start_normal)[scene, index]
        end_normal = _numpy(area.end_normal)[scene, index]
        own = _right_normal_np(end - start)
        start_residual = start_normal.astype(np.float64) - own
        end_residual = end_normal.astype(np.float64) - own
        k = len(scene)
        # Vertices are matched by exact coordinates: the two edges meeting at a vertex were cut
        # from the same point, so their coordinates agree bit for bit. Most edges are followed
        # by the next one of the array; the rest (ring closures, reordered arrays) are matched
        # by sorting their free end and start vertices.
        candidate = np.full(k, -1, dtype=np.int64)
        if k > 1:
            follows = (scene[1:] == scene[:-1]) & np.all(end[:-1] == start[1:], axis=1)
            candidate[:-1] = np.where(follows, np.arange(1, k), -1)
        has_prev = np.zeros(k, dtype=bool)
        has_prev[candidate[candidate >= 0]] = True
        open_end, open_start = np.flatnonzero(candidate < 0), np.flatnonzero(~has_prev)
        if len(open_end) and len(open_start):
            key = np.concatenate(
                [
                    np.column_stack([scene[open_start], start[open_start]]).astype(np.float64),
                    np.column_stack([scene[open_end], end[open_end]]).astype(np.float64),
                ]
            )
            _, ids = np.unique(key, axis=0, return_inverse=True)
            ids = ids.reshape(-1)
            start_id, end_id = ids[: len(open_start)], ids[len(open_start) :]
            count = np.bincount(start_id, minlength=int(ids.max()) + 1)
            owner = np.full(len(count), -1, dtype=np.int64)
            owner[start_id] = open_start
            candidate[open_end] = np.where(count[end_id] == 1, owner[end_id], -1)
        c = np.maximum(candidate, 0)
        # Trust a match only where both stored pseudo-normals name the same neighbour (two
        # rings touching at a vertex, or an inconsistent array, fall back to the residual).
        agree_end = np.sum(end_residual * own[c], axis=1) > 1 - 1e-4
        agree_start = np.sum(start_residual[c] * own, axis=1) > 1 - 1e-4
        nxt = np.where((candidate >= 0) & agree_end & agree_start, candidate, -1)
        prev = np.full(k, -1, dtype=np.int64)
        has = nxt >= 0
        prev[nxt[has]] = np.flatnonzero(has)
        return cls(
            area.batch_size,
            scene,
            start,
            end,
            start_normal,
            end_normal,
            prev,
            nxt,
            start_residual,
            end_residual,
        )


def _padded_mask(index: np.ndarray, batch: int, width: int) -> np.ndarray:
    mask = np.zeros(batch * width, dtype=bool)
    mask[index] = True
    return mask.reshape(batch, width)


@dataclass(frozen=True)
class _AreaPlan:
    """The pieces of every edge for one warp kind, shared by all its powers (numpy)."""

    index: np.ndarray  # (S,) flat padded row of each piece
    mask: np.ndarray  # (B, W)
    source: np.ndarray  # (S,) edge of each piece
    p0: np.ndarray  # (S, 2) piece start before the warp
    p1: np.ndarray
    prev: np.ndarray  # (S,) piece ending at this piece's start, -1 if unknown
    next: np.ndarray
    whole: np.ndarray  # (S,) the piece is a whole stored edge

    @classmethod
    def build(
        cls, topo: _EdgeTopology, kind: str, border: float, max_edge_length: float
    ) -> _AreaPlan:
        s, e = topo.start, topo.end
        n = _pieces(s, e, np.ones(len(s), dtype=bool), kind, border, max_edge_length)
        p0, p1, source, prev, nxt, index, width = _kernels.pieces(
            s, e, n, topo.scene, topo.prev, topo.next, topo.batch
        )
        mask = _padded_mask(index, topo.batch, width)
        return cls(index, mask, source, p0, p1, prev, nxt, n[source] == 1)


def _residual_normal(residual: Tensor, at: Tensor, slope: Tensor, border: float) -> Tensor:
    """A stored neighbour normal (or 0 for an open end) pushed through the inverse transpose."""
    rx, ry = residual[..., 0], residual[..., 1]
    pushed = torch.stack([torch.where(at[..., 0] < border, rx, rx - slope * ry), ry], -1)
    size = torch.linalg.vector_norm(residual, dim=-1, keepdim=True)
    return torch.where(size > 0.5, _unit(pushed), torch.zeros_like(pushed))


def _warp_area(
    area: _Boundary,
    topo: _EdgeTopology,
    plan: _AreaPlan,
    kind: str,
    power: float,
    border: float,
    profiles: _Profiles | None,
) -> _Boundary:
    b, width = plan.mask.shape
    device = area.device
    if profiles is not None:
        starts, ends, sn, en = _kernels.warp_area(
            plan.p0, plan.p1, profiles.area_start, profiles.area_end, plan.prev, plan.next,
            plan.source, plan.whole,
            topo.start_residual, topo.end_residual, topo.start_normal, topo.end_normal,
            plan.index, kind, power, border, b * width,
        )  # fmt: skip
        return replace(
            area,
            start=torch.from_numpy(starts.reshape(b, width, 2)),
            end=torch.from_numpy(ends.reshape(b, width, 2)),
            start_normal=torch.from_numpy(sn.reshape(b, width, 2)),
            end_normal=torch.from_numpy(en.reshape(b, width, 2)),
            mask=torch.from_numpy(plan.mask),
        )

    def dev(array: np.ndarray) -> Tensor:
        return torch.as_tensor(array, device=device)

    p0, p1, prev, nxt = dev(plan.p0), dev(plan.p1), dev(plan.prev), dev(plan.next)
    src, whole, mask, index = dev(plan.source), dev(plan.whole), dev(plan.mask), dev(plan.index)
    w0 = _warp_xy(p0, kind, power, border)
    w1 = _warp_xy(p1, kind, power, border)
    normal = _right_normal((w1 - w0).double())
    has_prev, has_next = prev >= 0, nxt >= 0
    slope0 = _slope(p0[:, 0].double(), kind, power, border)
    slope1 = _slope(p1[:, 0].double(), kind, power, border)
    prev_normal = torch.where(
        has_prev[:, None],
        normal[prev.clamp_min(0)],
        _residual_normal(dev(topo.start_residual)[src], p0, slope0, border),
    )
    next_normal = torch.where(
        has_next[:, None],
        normal[nxt.clamp_min(0)],
        _residual_normal(dev(topo.end_residual)[src], p1, slope1, border),
    )
    start_normal = (normal + prev_normal).to(area.dtype)
    end_normal = (normal + next_normal).to(area.dtype)
    # Whole edges behind the border whose neighbours are too keep their stored normals bit for bit.
    fixed = (p0[:, 0] < border) & (p1[:, 0] < border)
    keep_start = whole & fixed & torch.where(has_prev, fixed[prev.clamp_min(0)], True)
    keep_end = whole & fixed & torch.where(has_next, fixed[nxt.clamp_min(0)], True)
    start_normal = torch.where(keep_start[:, None], dev(topo.start_normal)[src], start_normal)
    end_normal = torch.where(keep_end[:, None], dev(topo.end_normal)[src], end_normal)
    return replace(
        area,
        start=_scatter_padded(index, w0, mask),
        end=_scatter_padded(index, w1, mask),
        start_normal=_scatter_padded(index, start_normal, mask),
        end_normal=_scatter_padded(index, end_normal, mask),
        mask=mask,
    )


# ------------------------------------------------------------------------------ centrelines


@dataclass(frozen=True)
class _CenterlineSegments:
    """The real centreline points of a batch and the segment leaving each (any warp kind)."""

    batch: int
    scene: np.ndarray  # (K,)
    start: np.ndarray  # (K, 2) the point
    end: np.ndarray  # (K, 2) the next point of its polyline (itself at a polyline's end)
    follows: np.ndarray  # (K,) a next point exists
    yaw: np.ndarray  # (K,)
    cos: np.ndarray  # (K,) float64
    sin: np.ndarray
    polyline: np.ndarray  # (K,)
    none: np.ndarray  # (K,) -1: centreline points are not linked across segments

    @classmethod
    def build(cls, lines: Centerlines) -> _CenterlineSegments:
        mask, ids = _numpy(lines.mask), _numpy(lines.polyline)
        points, yaw = _numpy(lines.points), _numpy(lines.yaw)
        # Point i continues to point i + 1 when both are real and on the same polyline (the
        # segments of Centerlines.segments).
        has_next = np.zeros_like(mask)
        has_next[:, :-1] = mask[:, 1:] & mask[:, :-1] & (ids[:, 1:] == ids[:, :-1])
        scene, index = np.nonzero(mask)
        a = points[scene, index]
        follows = has_next[scene, index]
        z = np.where(follows[:, None], points[scene, np.minimum(index + 1, mask.shape[1] - 1)], a)
        yaws = yaw[scene, index]
        wide = yaws.astype(np.float64)
        return cls(
            lines.batch_size,
            scene,
            a,
            z,
            follows,
            yaws,
            np.cos(wide),
            np.sin(wide),
            ids[scene, index],
            np.full(len(scene), -1, dtype=np.int64),
        )


@dataclass(frozen=True)
class _CenterlinePlan:
    """Centreline points after cutting the bent segments, for one warp kind (numpy)."""

    index: np.ndarray  # (S,) flat padded row of each point
    mask: np.ndarray  # (B, W)
    points: np.ndarray  # (S, 2) before the warp
    yaw: np.ndarray  # (S,)
    cos: np.ndarray  # (S,) float64 cos(yaw), shared by every power
    sin: np.ndarray
    polyline: np.ndarray  # (B, W) padded polyline ids

    @classmethod
    def build(
        cls, seg: _CenterlineSegments, kind: str, border: float, max_edge_length: float
    ) -> _CenterlinePlan:
        # New points keep the yaw (and its cos, sin) of the point that starts their segment.
        n = _pieces(seg.start, seg.end, seg.follows, kind, border, max_edge_length)
        cut, _, source, _, _, flat, width = _kernels.pieces(
            seg.start, seg.end, n, seg.scene, seg.none, seg.none, seg.batch
        )
        padded = _padded_mask(flat, seg.batch, width)
        polyline = np.zeros(padded.size, dtype=np.int64)
        polyline[flat] = seg.polyline[source]
        return cls(
            flat,
            padded,
            cut,
            seg.yaw[source],
            seg.cos[source],
            seg.sin[source],
            polyline.reshape(padded.shape),
        )


def _warp_centerlines(
    lines: Centerlines,
    plan: _CenterlinePlan,
    kind: str,
    power: float,
    border: float,
    profiles: _Profiles | None,
) -> Centerlines:
    b, width = plan.mask.shape
    if profiles is not None:
        points = np.zeros((b * width, 2), dtype=plan.points.dtype)
        yaw = np.zeros(b * width, dtype=plan.yaw.dtype)
        _kernels.scatter_shift(plan.points, profiles.line_unit, plan.index, power, border, points)
        every = np.ones(len(plan.points), dtype=bool)
        _kernels.turn(
            plan.points, plan.yaw, plan.cos, plan.sin, every, profiles.line_slope, power, border,
            plan.index, yaw,
        )  # fmt: skip
        return replace(
            lines,
            points=torch.from_numpy(points.reshape(b, width, 2)),
            yaw=torch.from_numpy(yaw.reshape(b, width)),
            polyline=torch.from_numpy(plan.polyline),
            mask=torch.from_numpy(plan.mask),
        )
    device = lines.device
    p = torch.as_tensor(plan.points, device=device)
    plan_yaw = torch.as_tensor(plan.yaw, device=device)
    mask = torch.as_tensor(plan.mask, device=device)
    index = torch.as_tensor(plan.index, device=device)
    slope = _slope(p[:, 0], kind, power, border)
    heading = torch.stack([torch.cos(plan_yaw), torch.sin(plan_yaw)], -1)
    pushed = _push(p, heading, slope, border)
    turned = torch.where(
        p[:, 0] < border, plan_yaw, wrap_angle(torch.atan2(pushed[:, 1], pushed[:, 0]))
    )
    return replace(
        lines,
        points=_scatter_padded(index, _warp_xy(p, kind, power, border), mask),
        yaw=_scatter_padded(index, turned, mask),
        polyline=torch.as_tensor(plan.polyline, device=device),
        mask=mask,
    )


# ------------------------------------------------------------------------------ agents


def _warp_masked(points: Tensor, valid: Tensor, kind: str, power: float, border: float) -> Tensor:
    return torch.where(valid[..., None], _warp_xy(points, kind, power, border), points)


def _warp_heading(
    position: Tensor, heading: Tensor, valid: Tensor, kind: str, power: float, border: float
) -> Tensor:
    slope = _slope(position[..., 0], kind, power, border)
    c, s = torch.cos(heading), torch.sin(heading)
    turned = wrap_angle(torch.atan2(s + slope * c, c))
    moved = valid & (position[..., 0] >= border)
    return torch.where(moved, turned, heading)


def _retime(path: Tensor, valid: Tensor, scale: Tensor, extra: Sequence[Tensor]) -> list[Tensor]:
    """Move points along their own path so that every arc length from the first is scaled.

    Args:
        path: ``(B, K, 2)`` points, the first (``k = 0``) valid; the path joins the valid ones in
            order (invalid points repeat the previous valid one and are left as they were).
        valid: ``(B, K)``.
        scale: ``(B,)`` factors in (0, 1].
        extra: ``(B, K, D)`` per-point quantities interpolated like the positions.

    Returns:
        ``[path, *extra]`` at the re-timed points (invalid entries unchanged).
    """
    b, k = valid.shape
    steps = torch.arange(k, device=path.device).expand(b, k)
    last_valid = torch.cummax(torch.where(valid, steps, torch.zeros_like(steps)), 1).values
    filled = path.gather(1, last_valid[..., None].expand(-1, -1, 2))
    seg = torch.linalg.vector_norm(filled[:, 1:] - filled[:, :-1], dim=-1)
    arc = torch.cat([torch.zeros_like(seg[:, :1]), torch.cumsum(seg, 1)], 1)
    target = arc * scale[:, None]
    i = (torch.searchsorted(arc.contiguous(), target.contiguous(), right=True) - 1).clamp(0, k - 1)
    i1 = (i + 1).clamp_max(k - 1)
    a0, a1 = arc.gather(1, i), arc.gather(1, i1)
    frac = torch.where(a1 > a0, (target - a0) / (a1 - a0).clamp_min(1e-30), 0.0)[..., None]

    def interp(values: Tensor) -> Tensor:
        v = values.gather(1, last_valid[..., None].expand(-1, -1, values.shape[-1]))
        v0 = v.gather(1, i[..., None].expand(-1, -1, v.shape[-1]))
        v1 = v.gather(1, i1[..., None].expand(-1, -1, v.shape[-1]))
        out = v0 + frac * (v1 - v0)
        return torch.where(valid[..., None], out, values)

    return [interp(path), *(interp(x) for x in extra)]


def _speed_correct(
    position: Tensor,
    velocity: Tensor,
    heading: Tensor,
    valid: Tensor,
    future: Tensor,
    future_valid: Tensor,
    limit: float,
    dt: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Slow the targets (agent 0) down to ``limit`` m/s; returns the new fields and the scales."""
    hist, vel, head, hv = position[:, 0], velocity[:, 0], heading[:, 0], valid[:, 0]
    speed = torch.where(hv, torch.linalg.vector_norm(vel, dim=-1), 0.0)
    both = hv[:, 1:] & hv[:, :-1]
    step = torch.linalg.vector_norm(hist[:, 1:] - hist[:, :-1], dim=-1) / dt
    fastest = speed.amax(1)
    if step.shape[1]:
        fastest = torch.maximum(fastest, torch.where(both, step, 0.0).amax(1))
    scale = torch.where(
        hv[:, -1] & (fastest > limit), limit / fastest.clamp_min(1e-30), torch.ones_like(fastest)
    )
    if not bool((scale < 1).any()):
        return position, velocity, heading, future, scale
    # History from the current step backwards, so that the current position stays put.

    def back(t: Tensor) -> Tensor:
        return torch.flip(t, dims=[1])

    unit = torch.stack([torch.cos(head), torch.sin(head)], -1)
    new_hist, new_vel, new_unit = _retime(back(hist), back(hv), scale, [back(vel), back(unit)])
    new_vel = new_vel * scale[:, None, None]
    new_head = torch.atan2(new_unit[..., 1], new_unit[..., 0])
    new_head = torch.where(back(hv), wrap_angle(new_head), back(head))
    sel = (scale < 1)[:, None]
    position = position.clone()
    velocity = velocity.clone()
    heading = heading.clone()
    position[:, 0] = torch.where(sel[..., None], back(new_hist), hist)
    velocity[:, 0] = torch.where(sel[..., None], back(new_vel), vel)
    heading[:, 0] = torch.where(sel, back(new_head), head)
    # The future, from the current position (k = 0) along the warped path.
    start = torch.zeros_like(future[:, :1])
    path = torch.cat([start, future], 1)
    pvalid = torch.cat([torch.ones_like(future_valid[:, :1]), future_valid], 1)
    (new_future,) = _retime(path, pvalid, scale, [])
    future = torch.where(sel[..., None], new_future[:, 1:], future)
    return position, velocity, heading, future, scale


# ------------------------------------------------------------------------------ public API


def _check_variants(variants: Iterable[AttackVariant | tuple[str, float]]) -> list[AttackVariant]:
    out = []
    for i, v in enumerate(variants):
        try:
            kind, power = v
        except (TypeError, ValueError) as error:
            raise ValueError(f"variants[{i}]: expected a (kind, power) pair, got {v!r}") from error
        if kind not in KINDS:
            raise ValueError(
                f"variants[{i}]: kind expected one of {', '.join(KINDS)}, got {kind!r}"
            )
        if (
            isinstance(power, bool)
            or not isinstance(power, int | float)
            or not math.isfinite(power)
        ):
            raise ValueError(f"variants[{i}]: power expected a finite number, got {power!r}")
        out.append(AttackVariant(str(kind), float(power)))
    return out


def _check_settings(border: float, max_edge_length: float, dt: float) -> None:
    if not (isinstance(border, int | float) and math.isfinite(border)):
        raise ValueError(f"border: expected a finite number, got {border!r}")
    if not (isinstance(max_edge_length, int | float) and max_edge_length > 0):
        raise ValueError(
            f"max_edge_length: expected a positive number (math.inf warps vertices only), "
            f"got {max_edge_length!r}"
        )
    if not (isinstance(dt, int | float) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")


def attack_batch(
    batch: AgentBatch,
    variants: Iterable[AttackVariant | tuple[str, float]],
    *,
    border: float = BORDER,
    max_edge_length: float = 0.5,
    speed_correction: bool = False,
    dt: float = DEFAULT_DT,
    backend: Literal["auto", "numba", "torch"] = "auto",
) -> Iterator[AttackedBatch]:
    """Attacked copies of a batch, one per variant, vectorised over the batch.

    The edge neighbourhoods are found once per batch, the densification and the power-1 offset
    profiles once per warp kind (every warp is linear in its power); each variant then costs one
    pass over every field. Variants are produced lazily, in the order given (an evaluation loop
    holds one attacked batch at a time). The plans are built with numpy on the CPU whatever the
    batch's device; the torch path moves them to the device per variant.

    Each attacked sample's ``extras`` gain ``attack_kind``, ``attack_power`` and
    ``attack_speed_scale`` (1.0 unless the speed correction slowed the target down), ready to
    become columns of per-sample evaluation rows. Predictions made on an attacked batch are in
    the bent scene's agent frame (there is nothing to unwarp for scoring them on it).

    Args:
        batch: the batch (any device and floating dtype; agent frame).
        variants: ``(kind, power)`` pairs, e.g. :data:`~ontrack.attack.TABLE_II_VARIANTS` or
            :func:`~ontrack.attack.parse_variants`'s result.
        border: the warps' border, metres.
        max_edge_length: longest piece of a bent area edge or centreline segment, metres;
            ``math.inf`` warps vertices only (the paper's released code).
        speed_correction: slow each target down to the variant's feasibility limit (module
            docs); the factor is in each sample's ``extras["attack_speed_scale"]``.
        dt: seconds between history steps, for step speeds.
        backend: ``"numba"`` (compiled kernels, CPU tensors only), ``"torch"`` (any device) or
            ``"auto"`` (numba for CPU batches); both give the same values up to rounding.

    Yields:
        :class:`AttackedBatch` ``(kind, power, batch)``.

    Raises:
        ValueError: for an unknown kind, a non-finite power or border, a non-positive
            ``max_edge_length`` or ``dt`` (raised before anything is computed).
    """
    chosen = _check_variants(variants)
    _check_settings(border, max_edge_length, dt)
    on_cpu = batch.agent_position.device.type == "cpu"
    if backend not in ("auto", "numba", "torch"):
        raise ValueError(f"backend: expected 'auto', 'numba' or 'torch', got {backend!r}")
    if backend == "numba" and not on_cpu:
        raise ValueError("backend: 'numba' needs CPU tensors; use 'torch' (or 'auto') on GPU")
    use_numba = backend == "numba" or (backend == "auto" and on_cpu)
    return _attack_iter(
        batch, chosen, border, max_edge_length, speed_correction, float(dt), use_numba
    )


@dataclass(frozen=True)
class _Inputs:
    """Numpy views of the batch's moving fields, for the compiled path (shared by all kinds)."""

    position: np.ndarray
    valid: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    heading_cos: np.ndarray
    heading_sin: np.ndarray
    polyline: np.ndarray
    polyline_valid: np.ndarray
    direction: np.ndarray
    future: np.ndarray
    future_valid: np.ndarray

    @classmethod
    def build(cls, batch: AgentBatch) -> _Inputs:
        def view(t: Tensor) -> np.ndarray:
            return np.ascontiguousarray(_numpy(t))

        heading = view(batch.agent_heading)
        wide = heading.astype(np.float64)
        return cls(
            view(batch.agent_position),
            view(batch.agent_valid),
            view(batch.agent_velocity),
            heading,
            np.cos(wide),
            np.sin(wide),
            view(batch.polyline_position),
            view(batch.polyline_valid),
            view(batch.polyline_direction),
            view(batch.future),
            view(batch.future_valid),
        )


@dataclass(frozen=True)
class _Profiles:
    """Offsets and slopes of the power-1 warp of one kind at every point (compiled path).

    Every warp is linear in its power, so a variant only scales these.
    """

    agent_unit: np.ndarray
    agent_slope: np.ndarray
    polyline_unit: np.ndarray
    polyline_slope: np.ndarray
    future_unit: np.ndarray
    area_start: np.ndarray
    area_end: np.ndarray
    line_unit: np.ndarray
    line_slope: np.ndarray

    @classmethod
    def build(
        cls,
        inputs: _Inputs,
        area: _AreaPlan,
        lines: _CenterlinePlan,
        kind: str,
        border: float,
    ) -> _Profiles:
        def unit(points: np.ndarray, derivative: int = 0) -> np.ndarray:
            return _kernels.profile(points[..., 0], kind, border, derivative)

        return cls(
            unit(inputs.position),
            unit(inputs.position, 1),
            unit(inputs.polyline),
            unit(inputs.polyline, 1),
            unit(inputs.future),
            unit(area.p0),
            unit(area.p1),
            unit(lines.points),
            unit(lines.points, 1),
        )


def _attack_iter(
    batch: AgentBatch,
    variants: list[AttackVariant],
    border: float,
    max_edge_length: float,
    speed_correction: bool,
    dt: float,
    use_numba: bool,
) -> Iterator[AttackedBatch]:
    topo = _EdgeTopology.build(batch.area)
    segments = _CenterlineSegments.build(batch.centerlines)
    inputs = _Inputs.build(batch) if use_numba else None
    plans: dict[str, tuple[_AreaPlan, _CenterlinePlan, _Profiles | None]] = {}
    for kind, power in variants:
        if kind not in plans:
            area_plan = _AreaPlan.build(topo, kind, border, max_edge_length)
            line_plan = _CenterlinePlan.build(segments, kind, border, max_edge_length)
            profiles = (
                None
                if inputs is None
                else _Profiles.build(inputs, area_plan, line_plan, kind, border)
            )
            plans[kind] = (area_plan, line_plan, profiles)
        area_plan, line_plan, profiles = plans[kind]
        attacked = _attack_one(
            batch, topo, area_plan, line_plan, inputs, profiles, kind, power, border,
            speed_correction, dt,
        )  # fmt: skip
        yield AttackedBatch(kind, power, attacked)


def _moving_fields(
    batch: AgentBatch,
    inputs: _Inputs | None,
    profiles: _Profiles | None,
    kind: str,
    power: float,
    border: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Warped agent positions, velocities, headings, polyline points, directions and future."""
    if inputs is not None and profiles is not None:
        k, i, f = _kernels, inputs, profiles
        arrays = (
            k.shift(i.position, i.valid, f.agent_unit, power, border),
            k.tangents(
                i.position, i.velocity, i.valid, f.agent_slope, power, border, normalise=False
            ),
            k.turn(
                i.position,
                i.heading,
                i.heading_cos,
                i.heading_sin,
                i.valid,
                f.agent_slope,
                power,
                border,
            ),
            k.shift(i.polyline, i.polyline_valid, f.polyline_unit, power, border),
            k.tangents(
                i.polyline,
                i.direction,
                i.polyline_valid,
                f.polyline_slope,
                power,
                border,
                normalise=True,
            ),
            k.shift(i.future, i.future_valid, f.future_unit, power, border),
        )
        return tuple(torch.from_numpy(a) for a in arrays)  # type: ignore[return-value]
    pos, valid = batch.agent_position, batch.agent_valid
    ppos, pvalid = batch.polyline_position, batch.polyline_valid
    slope = _slope(pos[..., 0], kind, power, border)
    velocity = torch.where(
        valid[..., None], _push(pos, batch.agent_velocity, slope, border), batch.agent_velocity
    )
    heading = _warp_heading(pos, batch.agent_heading, valid, kind, power, border)
    pslope = _slope(ppos[..., 0], kind, power, border)
    pdir = _push(ppos, batch.polyline_direction, pslope, border)
    pdir = torch.where(
        (pvalid & (ppos[..., 0] >= border))[..., None], _unit(pdir), batch.polyline_direction
    )
    return (
        _warp_masked(pos, valid, kind, power, border),
        velocity,
        heading,
        _warp_masked(ppos, pvalid, kind, power, border),
        pdir,
        _warp_masked(batch.future, batch.future_valid, kind, power, border),
    )


def _attack_one(
    batch: AgentBatch,
    topo: _EdgeTopology,
    area_plan: _AreaPlan,
    line_plan: _CenterlinePlan,
    inputs: _Inputs | None,
    profiles: _Profiles | None,
    kind: str,
    power: float,
    border: float,
    speed_correction: bool,
    dt: float,
) -> AgentBatch:
    if power == 0:
        # Nothing moves: an infinite border makes every field come back bit for bit (headings
        # and directions included, which would otherwise be recomputed through atan2).
        border = math.inf
    position, velocity, heading, ppos, pdir, future = _moving_fields(
        batch, inputs, profiles, kind, power, border
    )
    valid = batch.agent_valid
    scale = torch.ones(batch.batch_size, dtype=torch.float64, device=valid.device)
    if speed_correction:
        position, velocity, heading, future, scale = _speed_correct(
            position,
            velocity,
            heading,
            valid,
            future,
            batch.future_valid,
            speed_limit(kind, power, border),
            dt,
        )
    scales = scale.tolist()
    extras = []
    for i, e in enumerate(batch.extras or tuple({} for _ in range(batch.batch_size))):
        new = dict(e)
        new.update(attack_kind=kind, attack_power=float(power), attack_speed_scale=float(scales[i]))
        ends = new.get("maneuver_endpoints")
        if isinstance(ends, np.ndarray) and ends.ndim == 2 and ends.shape[1] == 2:
            new["maneuver_endpoints"] = _warp_xy(torch.as_tensor(ends), kind, power, border).numpy()
        extras.append(new)
    return replace(
        batch,
        agent_position=position,
        agent_heading=heading,
        agent_velocity=velocity,
        polyline_position=ppos,
        polyline_direction=pdir,
        future=future,
        area=_warp_area(batch.area, topo, area_plan, kind, power, border, profiles),
        centerlines=_warp_centerlines(batch.centerlines, line_plan, kind, power, border, profiles),
        extras=tuple(extras),
    )


def _sample_from_batch(batch: AgentBatch, template: AgentSample) -> AgentSample:
    """The single sample of a one-sample batch, with the dtypes of ``template``."""

    def arr(t: Tensor, like: np.ndarray) -> np.ndarray:
        return t[0].detach().cpu().numpy().astype(like.dtype, copy=False)

    lines = batch.centerlines
    keep = lines.mask[0].cpu().numpy()
    return replace(
        template,
        agent_position=arr(batch.agent_position, template.agent_position),
        agent_heading=arr(batch.agent_heading, template.agent_heading),
        agent_velocity=arr(batch.agent_velocity, template.agent_velocity),
        polyline_position=arr(batch.polyline_position, template.polyline_position),
        polyline_direction=arr(batch.polyline_direction, template.polyline_direction),
        future=arr(batch.future, template.future),
        area_edges=batch.area.edge_arrays(0).astype(template.area_edges.dtype),
        centerline_points=lines.points[0]
        .cpu()
        .numpy()[keep]
        .astype(template.centerline_points.dtype),
        centerline_yaw=lines.yaw[0].cpu().numpy()[keep].astype(template.centerline_yaw.dtype),
        centerline_polyline=lines.polyline[0].cpu().numpy()[keep].astype(np.int64),
        extras=dict(batch.extras[0]),
    )


def attack_sample(
    sample: AgentSample,
    kind: str,
    power: float,
    *,
    border: float = BORDER,
    max_edge_length: float = 0.5,
    speed_correction: bool = False,
    dt: float = DEFAULT_DT,
) -> AgentSample:
    """An attacked copy of one sample (the per-sample form of :func:`attack_batch`).

    Computed in float64 and stored with the sample's own dtypes; see the module docs for what is
    warped and how.

    Args:
        sample: the sample (agent frame).
        kind: one of :data:`~ontrack.attack.KINDS`.
        power: the warp's power, metres.
        border: the warp's border, metres.
        max_edge_length: longest piece of a bent area edge or centreline segment, metres
            (``math.inf``: vertices only).
        speed_correction: slow the target down to the feasibility limit.
        dt: seconds between history steps.

    Returns:
        A new :class:`~ontrack.data.samples.AgentSample`; ``extras`` gains ``attack_kind``,
        ``attack_power`` and ``attack_speed_scale``.
    """
    batch = collate_samples([sample], dtype=torch.float64)
    (result,) = attack_batch(
        batch,
        [(kind, power)],
        border=border,
        max_edge_length=max_edge_length,
        speed_correction=speed_correction,
        dt=dt,
    )
    return _sample_from_batch(result.batch, sample)
