"""The scene attack on a whole scene: every track and map feature bent in one target's frame.

:func:`warp_scene` takes a world-frame :class:`~ontrack.data.scene.Scene`, the target to
predict and the current step of one sample, and returns the scene as the attack bends it: the
world points are taken into that target's agent frame at the current step (origin at its
position, +x along its heading), moved by :func:`~ontrack.attack.warps.warp_points`, and taken
back to world coordinates. What moves, and how, follows :mod:`ontrack.attack.scene` field for
field, only on the whole scene instead of a cropped sample:

- every track at every valid step (other agents, the target's whole past and future); with the
  ``faithful`` protocol headings and velocities go through the warp's Jacobian
  (:func:`~ontrack.attack.warps.warp_directions`); with ``paper`` only the positions up to the
  current step move (the released code keeps the ground truth, headings and velocities);
- the drivable-area rings and the road edges (the map boundary of the losses): with
  ``faithful`` every edge on which the warp bends straight lines is cut into equal pieces of at
  most ``max_edge_length`` first (the cut of ``attack_sample``), so the warped boundary follows
  the bent road; with ``paper`` vertices only;
- centrelines, road lines and the other map features (model input; centrelines are also what
  the direction metric reads): cut the same way under both protocols (the samples' polylines
  are resampled every 0.5 m before the sample-level attack moves them), then warped; crosswalks
  (a few metres across, and four corners in Argoverse 2 files) move by their vertices;
  a centreline's stored yaw goes through the Jacobian with ``faithful`` (a cut point keeps the
  yaw of the point that starts its segment, as in ``attack_sample``);
- with ``speed_correction`` (not with ``paper``) the target is slowed down to the variant's
  feasibility limit: the scale comes from the sample's history window (``history_steps``)
  exactly as :func:`~ontrack.attack.attack_sample` computes it, and is applied to the target's
  whole past and future (a window step moves as it does in the sample).

Points with agent-frame ``x < border`` come back bit for bit (no round trip through the frame),
as do headings and velocities there.

The whole-scene warp and the sample-level warp agree wherever a sample sees the scene, except
where cropping and warping do not commute: an edge crossing the 200 m crop circle is cut into
pieces before the crop here and after it in ``attack_sample``, warped points can cross the crop
circle or a polyline window's border, and the readers resample polylines after the warp.
``docs`` of :mod:`ontrack.attack.export` give the measured differences.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, NamedTuple

import numpy as np
import torch

from ontrack.attack import _kernels
from ontrack.attack._plans import _pieces
from ontrack.attack._speed import speed_correct
from ontrack.attack.scene import DEFAULT_DT, _check_protocol, _check_settings, _check_variants
from ontrack.attack.warps import BORDER, AttackProtocol, speed_limit, warp_directions, warp_points
from ontrack.data.scene import FloatArray, MapData, Scene, Tracks
from ontrack.geometry.frames import to_agent, to_world, wrap_angle

__all__ = ["WarpedScene", "warp_scene"]


class WarpedScene(NamedTuple):
    """A scene bent by one variant (:func:`warp_scene`) and the target's speed scale.

    Attributes:
        scene: the bent scene (world coordinates).
        speed_scale: the factor the target was slowed down by (1.0 when not corrected).
    """

    scene: Scene
    speed_scale: float


class _Frame(NamedTuple):
    """The warp of one variant in one agent frame."""

    origin: FloatArray
    yaw: float
    kind: str
    power: float
    border: float

    def agent(self, world: Any) -> FloatArray:
        yaw = np.asarray(self.yaw, dtype=np.float64)
        return np.asarray(to_agent(np.asarray(world, dtype=np.float64), self.origin, yaw))

    def world(self, agent: Any) -> FloatArray:
        yaw = np.asarray(self.yaw, dtype=np.float64)
        return np.asarray(to_world(np.asarray(agent, dtype=np.float64), self.origin, yaw))


def _segments(sizes: Any, closed: Any) -> tuple[Any, Any]:
    """``(start, end)`` point indices of every segment of concatenated polylines or rings."""
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    point = np.arange(int(np.sum(sizes)), dtype=np.int64)
    feature = np.repeat(np.arange(len(sizes)), sizes)
    last = offsets + sizes - 1
    has_next = point < last[feature]
    start = point[has_next]
    end = start + 1
    rings = np.flatnonzero(closed & (sizes >= 2))
    start = np.concatenate([start, last[rings]])
    end = np.concatenate([end, offsets[rings]])
    order = np.lexsort((start, feature[start]))
    return start[order], end[order]


def _warp_lines(
    features: tuple[FloatArray, ...],
    closed: bool,
    frame: _Frame,
    longest: float,
    *,
    turn_yaw: bool = True,
) -> tuple[FloatArray, ...]:
    """Map features ``(N, 2|3)`` bent together; a third column is a centreline yaw.

    Every segment (a ring's closing one too) that meets the warp's bent interval is cut into
    equal pieces of at most ``longest`` metres by the cut of the sample-level attack; a cut
    point keeps the yaw of the vertex that starts its segment (as ``attack_sample``) and with
    ``turn_yaw`` every yaw then goes through the warp's Jacobian. Vertices below the border
    come back bit for bit.
    """
    arrays = [np.asarray(f, dtype=np.float64) for f in features]
    if not arrays:
        return ()
    sizes = np.array([len(a) for a in arrays], dtype=np.int64)
    width = max(a.shape[1] if a.ndim == 2 else 2 for a in arrays)
    flat = np.concatenate([a.reshape(len(a), -1) for a in arrays]) if sizes.sum() else None
    if flat is None:
        return tuple(arrays)
    xy = flat[:, :2]
    agent = frame.agent(xy)
    start, end = _segments(sizes, np.full(len(sizes), closed))
    count = np.ones(len(start), dtype=np.int64)
    if not math.isinf(longest):
        cut = np.ones(len(start), dtype=bool)
        count = _pieces(agent[start], agent[end], cut, frame.kind, frame.border, longest)
    none = np.full(len(start), -1, dtype=np.int64)
    p0, _, source, _, _, _, _ = _kernels.pieces(
        agent[start], agent[end], count, np.zeros(len(start), dtype=np.int64), none, none, 1
    )
    first = np.ones(len(source), dtype=bool)
    first[1:] = source[1:] != source[:-1]
    owner = start[source]  # the vertex that starts each piece's segment
    vertex = np.where(first, owner, -1)
    feature = np.repeat(np.arange(len(sizes)), sizes)
    piece_feature = feature[owner]
    per_feature = np.bincount(piece_feature, minlength=len(sizes))
    if not closed:  # an open polyline ends with its last vertex
        last = np.concatenate([[0], np.cumsum(sizes)])[1:] - 1
        at = np.cumsum(per_feature)
        keep = sizes > 0
        p0 = np.insert(p0, at[keep], agent[last[keep]], axis=0)
        vertex = np.insert(vertex, at[keep], last[keep])
        owner = np.insert(owner, at[keep], last[keep])
        per_feature = per_feature + keep
    out = frame.world(warp_points(p0, frame.kind, frame.power, frame.border))
    fixed = (vertex >= 0) & (p0[:, 0] < frame.border)
    out[fixed] = xy[vertex[fixed]]
    if width >= 3:
        heading = flat[owner, 2]
        if turn_yaw:
            local = heading - frame.yaw
            vec = np.stack([np.cos(local), np.sin(local)], -1)
            turned = warp_directions(p0, vec, frame.kind, frame.power, frame.border)
            new = wrap_angle(np.arctan2(turned[:, 1], turned[:, 0]) + frame.yaw)
            heading = np.where(p0[:, 0] < frame.border, heading, new)
        out = np.column_stack([out, heading])
    return tuple(np.split(out, np.cumsum(per_feature)[:-1]))


def _warp_map(m: MapData, frame: _Frame, longest: float, paper: bool) -> MapData:
    """Every map feature bent (module docs); the boundary is cut only when not ``paper``."""
    boundary_cut = math.inf if paper else longest
    return replace(
        m,
        drivable_rings=_warp_lines(m.drivable_rings, True, frame, boundary_cut),
        centerlines=_warp_lines(m.centerlines, False, frame, longest, turn_yaw=not paper),
        road_edges=_warp_lines(m.road_edges, False, frame, boundary_cut),
        road_lines=_warp_lines(m.road_lines, False, frame, longest),
        crosswalks=_warp_lines(m.crosswalks, True, frame, math.inf),
        other_polylines=_warp_lines(m.other_polylines, False, frame, longest),
    )


def _warp_tracks(tracks: Tracks, frame: _Frame, paper: bool, current: int) -> tuple[Any, Any, Any]:
    """``(position, heading, velocity)`` of every track bent (world frame, float64).

    With ``paper`` only the histories (steps up to ``current``) move, positions only: the
    released code leaves the ground truth as recorded.
    """
    pos = np.asarray(tracks.position, dtype=np.float64)
    agent = frame.agent(pos)
    moved = tracks.valid & (agent[..., 0] >= frame.border)
    if paper:
        moved = moved & (np.arange(tracks.num_steps) <= current)
    position = np.where(
        moved[..., None],
        frame.world(warp_points(agent, frame.kind, frame.power, frame.border)),
        pos,
    )
    if paper:
        return position, tracks.heading, tracks.velocity
    c, s = math.cos(frame.yaw), math.sin(frame.yaw)
    rot = np.array([[c, -s], [s, c]])
    vel_agent = tracks.velocity @ rot  # R(-yaw) v
    vel = warp_directions(agent, vel_agent, frame.kind, frame.power, frame.border) @ rot.T
    local = tracks.heading - frame.yaw
    unit = np.stack([np.cos(local), np.sin(local)], -1)
    turned = warp_directions(agent, unit, frame.kind, frame.power, frame.border)
    heading = wrap_angle(np.arctan2(turned[..., 1], turned[..., 0]) + frame.yaw)
    return (
        position,
        np.where(moved, heading, tracks.heading),
        np.where(moved[..., None], vel, tracks.velocity),
    )


def _slow_target(
    position: FloatArray,
    heading: FloatArray,
    velocity: FloatArray,
    valid: Any,
    target: int,
    current: int,
    frame: _Frame,
    history_steps: int,
    dt: float,
) -> float:
    """Slow the target down in place (:func:`~ontrack.attack._speed.speed_correct`); its scale."""
    c, s = math.cos(frame.yaw), math.sin(frame.yaw)
    rot = np.array([[c, -s], [s, c]])
    past = slice(0, current + 1)
    after = slice(current + 1, None)

    def t(a: Any) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(a))

    hist = frame.agent(position[target, past])
    fut = frame.agent(position[target, after])
    new_hist, new_vel, new_head, new_fut, scale = speed_correct(
        t(hist)[None, None],
        t(velocity[target, past] @ rot)[None, None],
        t(wrap_angle(heading[target, past] - frame.yaw))[None, None],
        t(valid[target, past])[None, None],
        t(fut)[None],
        t(valid[target, after])[None],
        speed_limit(frame.kind, frame.power, frame.border),
        dt,
        scale_steps=history_steps,
    )
    factor = float(scale[0])
    if factor < 1.0:
        position[target, past] = frame.world(new_hist[0, 0].numpy())
        velocity[target, past] = new_vel[0, 0].numpy() @ rot.T
        heading[target, past] = wrap_angle(new_head[0, 0].numpy() + frame.yaw)
        position[target, after] = frame.world(new_fut[0].numpy())
    return factor


def warp_scene(
    scene: Scene,
    target: int,
    current: int,
    kind: str,
    power: float,
    *,
    protocol: AttackProtocol | str = AttackProtocol.FAITHFUL,
    border: float = BORDER,
    max_edge_length: float = 0.5,
    speed_correction: bool | None = None,
    history_steps: int = 21,
    dt: float = DEFAULT_DT,
    scenario_id: str | None = None,
) -> WarpedScene:
    """One variant of the scene attack on a whole scene, in one target's frame (module docs).

    Args:
        scene: the scene (world frame), on the time grid of the samples.
        target: track index of the target (the agent to predict); valid at ``current``.
        current: the sample's current step: the frame is the target's pose there.
        kind: one of :data:`~ontrack.attack.KINDS`.
        power: the warp's power, metres.
        protocol: what is warped (:class:`~ontrack.attack.AttackProtocol`; every protocol but
            ``paper`` warps as ``faithful`` does).
        border: the warp's border, metres.
        max_edge_length: longest piece of a bent edge or segment, metres.
        speed_correction: slow the target down to the variant's feasibility limit.
        history_steps: the sample's history window (steps up to and including ``current``),
            over which the speed correction's scale is taken.
        dt: seconds between steps, for step speeds.
        scenario_id: the bent scene's id (default: the scene's own).

    Returns:
        :class:`WarpedScene`: the scene with its tracks and map bent, ``target_indices``
        ``[target]``, ``current_index`` ``current`` and ``attributes["attack"]`` (kind, power,
        protocol, speed scale); and the speed scale.

    Raises:
        ValueError: an unknown kind or protocol, a bad setting (as
            :func:`~ontrack.attack.attack_batch`), the speed correction with ``paper``, or a
            target not valid at ``current``.
    """
    ((kind, power),) = _check_variants([(kind, power)])
    _check_settings(border, max_edge_length, dt)
    how, speed_correction = _check_protocol(protocol, speed_correction)
    tracks = scene.tracks
    if not (0 <= target < tracks.num_agents and 0 <= current < tracks.num_steps):
        raise ValueError(f"target {target} / current step {current}: outside the scene")
    if not tracks.valid[target, current]:
        raise ValueError(f"target {target}: not valid at the current step {current}")
    origin = np.asarray(tracks.position[target, current], dtype=np.float64).copy()
    frame = _Frame(origin, float(tracks.heading[target, current]), str(kind), float(power), border)
    paper = how is AttackProtocol.PAPER
    bent, bent_map, scale = tracks, scene.map, 1.0
    if power != 0:  # a power of 0 gives the scene back as it is
        position, heading, velocity = (
            np.array(a, dtype=np.float64) for a in _warp_tracks(tracks, frame, paper, current)
        )
        if speed_correction:
            scale = _slow_target(
                position, heading, velocity, tracks.valid, target, current, frame, history_steps, dt
            )
        bent = replace(tracks, position=position, heading=heading, velocity=velocity)
        bent_map = _warp_map(scene.map, frame, max_edge_length, paper)
    attrs = dict(scene.attributes)
    attrs["attack"] = dict(
        kind=str(kind), power=float(power), protocol=how.value, speed_scale=scale,
        original_scenario_id=scene.scenario_id,
    )  # fmt: skip
    out = replace(
        scene,
        scenario_id=scene.scenario_id if scenario_id is None else scenario_id,
        tracks=bent,
        map=bent_map,
        target_indices=np.asarray([target], dtype=np.int64),
        current_index=int(current),
        attributes=attrs,
    )
    return WarpedScene(out, scale)
