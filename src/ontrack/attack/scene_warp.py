"""The scene attack on a whole scene: every track and map feature bent in one target's frame.

:func:`warp_scene` takes a world-frame :class:`~ontrack.data.scene.Scene`, the target to
predict and the current step of one sample, and returns the scene as the attack bends it: the
world points are taken into that target's agent frame at the current step (origin at its
position, +x along its heading), moved by :func:`~ontrack.attack.warps.warp_points`, and taken
back to world coordinates. What moves, and how, follows :mod:`ontrack.attack.scene` field for
field, only on the whole scene instead of a cropped sample:

- every track at every valid step (other agents, the target's whole past and future); with the
  ``faithful`` protocol headings and velocities go through the warp's Jacobian
  (:func:`~ontrack.attack.warps.warp_directions`); with ``paper`` they stay as recorded;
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

    def agent(self, world: FloatArray) -> FloatArray:
        return np.asarray(to_agent(world, self.origin, np.float64(self.yaw)), dtype=np.float64)

    def world(self, agent: FloatArray) -> FloatArray:
        return np.asarray(to_world(agent, self.origin, np.float64(self.yaw)), dtype=np.float64)


def _cut(agent: FloatArray, closed: bool, frame: _Frame, longest: float) -> tuple[FloatArray, Any]:
    """A polyline (or ring) cut where the warp bends it: ``(points, source vertex or -1)``.

    Every segment (a ring's closing one too) that meets the warp's bent interval is cut into
    equal pieces of at most ``longest`` metres by the cut of the sample-level attack; a cut point
    has source -1, a vertex of the input its index.
    """
    n = len(agent)
    if n < 2 or math.isinf(longest):
        return agent, np.arange(n)
    ends = np.roll(agent, -1, axis=0) if closed else agent[1:]
    starts = agent if closed else agent[:-1]
    count = _pieces(
        starts, ends, np.ones(len(starts), dtype=bool), frame.kind, frame.border, longest
    )
    none = np.full(len(starts), -1, dtype=np.int64)
    p0, _, source, _, _, _, _ = _kernels.pieces(
        starts, ends, count, np.zeros(len(starts), dtype=np.int64), none, none, 1
    )
    first = np.concatenate([[True], source[1:] != source[:-1]])
    vertex = np.where(first, source, -1)
    if not closed:
        p0 = np.concatenate([p0, agent[-1:]])
        vertex = np.concatenate([vertex, [n - 1]])
    return p0, vertex


def _warp_line(
    world: FloatArray,
    closed: bool,
    frame: _Frame,
    longest: float,
    *,
    turn_yaw: bool = True,
) -> FloatArray:
    """One map feature ``(N, 2|3)`` bent; a third column is a centreline yaw.

    A cut point keeps the yaw of the vertex that starts its segment (as ``attack_sample``);
    with ``turn_yaw`` every yaw then goes through the warp's Jacobian.
    """
    arr = np.asarray(world, dtype=np.float64)
    xy = arr[:, :2]
    agent, vertex = _cut(frame.agent(xy), closed, frame, longest)
    out = frame.world(warp_points(agent, frame.kind, frame.power, frame.border))
    keep = (vertex >= 0) & (agent[:, 0] < frame.border)
    out[keep] = xy[vertex[keep]]
    if arr.shape[1] < 3:
        return out
    heading = arr[np.maximum.accumulate(np.where(vertex >= 0, vertex, 0)), 2]
    if turn_yaw:
        local = heading - frame.yaw
        vec = np.stack([np.cos(local), np.sin(local)], -1)
        turned = warp_directions(agent, vec, frame.kind, frame.power, frame.border)
        new = wrap_angle(np.arctan2(turned[:, 1], turned[:, 0]) + frame.yaw)
        heading = np.where(agent[:, 0] < frame.border, heading, new)
    return np.column_stack([out, heading])


def _warp_map(m: MapData, frame: _Frame, longest: float, paper: bool) -> MapData:
    """Every map feature bent (module docs); the boundary is cut only when not ``paper``."""
    boundary_cut = math.inf if paper else longest

    def lines(features: tuple[FloatArray, ...], closed: bool, cut: float) -> tuple[Any, ...]:
        return tuple(_warp_line(f, closed, frame, cut) for f in features)

    return replace(
        m,
        drivable_rings=lines(m.drivable_rings, True, boundary_cut),
        centerlines=tuple(
            _warp_line(c, False, frame, longest, turn_yaw=not paper) for c in m.centerlines
        ),
        road_edges=lines(m.road_edges, False, boundary_cut),
        road_lines=lines(m.road_lines, False, longest),
        crosswalks=lines(m.crosswalks, True, math.inf),
        other_polylines=lines(m.other_polylines, False, longest),
    )


def _warp_tracks(tracks: Tracks, frame: _Frame, paper: bool) -> tuple[Any, Any, Any]:
    """``(position, heading, velocity)`` of every track bent (world frame, float64)."""
    pos = np.asarray(tracks.position, dtype=np.float64)
    agent = frame.agent(pos)
    moved = tracks.valid & (agent[..., 0] >= frame.border)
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
    speed_correction: bool = False,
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
    how = _check_protocol(protocol, speed_correction)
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
            np.array(a, dtype=np.float64) for a in _warp_tracks(tracks, frame, paper)
        )
        if speed_correction:
            scale = _slow_target(
                position, heading, velocity, tracks.valid, target, current, frame, history_steps, dt
            )
        bent = replace(tracks, position=position, heading=heading, velocity=velocity)
        bent_map = _warp_map(scene.map, frame, max_edge_length, paper)
    attrs = dict(scene.attributes)
    attrs["attack"] = {
        "kind": str(kind),
        "power": float(power),
        "protocol": how.value,
        "speed_scale": scale,
        "original_scenario_id": scene.scenario_id,
    }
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
