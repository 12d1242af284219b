"""Synthetic agent-centric batches drawn directly, for benchmarks and model tests (no dataset).

:func:`make_synthetic_batch` draws simple scenes: a road of two lanes along a circular arc (or a
straight line), the target driving along its lane at constant speed, a few other vehicles on
either lane, lane centrelines and road edges as map polylines, the road band as drivable area.
Unlike :func:`~ontrack.data.synthetic.generate_scenes` (whole scenes that go through sample
extraction), the batch is built in the agent frame at any size, in a few milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ontrack.data.batch import POLYLINE_TYPES, AgentBatch
from ontrack.data.scene import OBJECT_TYPES, ObjectType
from ontrack.maps.boundary import DrivableArea
from ontrack.maps.centerlines import Centerlines

FloatArray = np.ndarray

_LANE_WIDTH = 3.5
_LANE = POLYLINE_TYPES.index("LANE")
_EDGE = POLYLINE_TYPES.index("ROAD_EDGE")
_VEHICLE = OBJECT_TYPES.index(ObjectType.VEHICLE)
_OTHER_AGENT = OBJECT_TYPES.index(ObjectType.OTHER)


def _arc(s: FloatArray, curvature: float, lateral: float) -> tuple[FloatArray, FloatArray]:
    """Points at arc length ``s`` along a curve from the origin heading +x, offset left."""
    heading = curvature * s
    if abs(curvature) < 1e-6:
        x, y = s.copy(), np.zeros_like(s)
    else:
        x = np.sin(heading) / curvature
        y = (1.0 - np.cos(heading)) / curvature
    x = x - lateral * np.sin(heading)
    y = y + lateral * np.cos(heading)
    return np.stack([x, y], axis=-1), heading


def make_synthetic_batch(
    batch_size: int = 4,
    seed: int = 0,
    *,
    num_agents: int = 4,
    history_steps: int = 11,
    future_steps: int = 30,
    num_polylines: int = 16,
    points_per_polyline: int = 10,
    point_spacing: float = 2.0,
    dt: float = 0.1,
    dtype: torch.dtype = torch.float32,
) -> AgentBatch:
    """Draw a batch of simple synthetic agent-centric samples.

    Each sample: a two-lane road along an arc of curvature in ``[-0.03, 0.03]`` 1/m (a third of
    them straight), the target (agent 0) at the origin heading +x at 4-12 m/s in the right lane;
    other agents ahead of or behind it on either lane, some appearing part-way through the
    history, the last agent slot of odd samples left as padding. Map: both lane centrelines
    (``LANE``) and both road edges (``ROAD_EDGE``) from 40 m behind to 110 m ahead, resampled
    every ``point_spacing`` metres, split into pieces of ``points_per_polyline`` points; the
    ``num_polylines`` pieces nearest the origin are kept (the rest of the slots are padding).

    Args:
        batch_size: ``B``.
        seed: random seed (same seed, same batch).
        num_agents: ``N`` (target included), >= 1.
        history_steps: ``H`` (current step included).
        future_steps: ``T``.
        num_polylines: ``L``.
        points_per_polyline: ``S``.
        point_spacing: metres between polyline points.
        dt: seconds per step.
        dtype: floating dtype of the tensors and maps.

    Returns:
        An :class:`AgentBatch` whose ``area`` is the road band and whose ``centerlines`` are the
        two lanes (agent frame = world frame: ``origin`` 0, ``yaw`` 0).
    """
    if num_agents < 1:
        raise ValueError(f"num_agents must be >= 1, got {num_agents}")
    rng = np.random.default_rng(seed)
    arrays = _BatchArrays.zeros(
        batch_size, num_agents, history_steps, future_steps, num_polylines, points_per_polyline
    )
    rings: list[list[FloatArray]] = []
    lanes: list[list[FloatArray]] = []
    t_hist = (np.arange(history_steps) - (history_steps - 1)) * dt
    t_fut = np.arange(1, future_steps + 1) * dt
    # (the order of the draws below is part of what a seed means)
    for b in range(batch_size):
        curvature = 0.0 if rng.random() < 1 / 3 else float(rng.uniform(-0.03, 0.03))
        speed = float(rng.uniform(4.0, 12.0))
        arrays.place_target(b, curvature, speed, t_hist, t_fut)
        last_real = num_agents - 1 if (b % 2 == 1 and num_agents > 1) else num_agents
        for i in range(1, last_real):
            arrays.place_other(rng, b, i, curvature, t_hist)
        arrays.clear_invalid(b)
        ring, lane_lines = arrays.place_road(b, curvature, point_spacing)
        rings.append([ring])
        lanes.append(lane_lines)
    return arrays.to_batch(rings, lanes, dtype, seed)


@dataclass(frozen=True)
class _BatchArrays:
    """The float64 / int / bool arrays of a synthetic batch while it is drawn (agent frame).

    Attributes are the :class:`AgentBatch` fields of the same meaning: ``pos``, ``head``,
    ``vel`` ``(B, N, H[, 2])``, ``size`` ``(B, N, 2)``, ``kind`` ``(B, N)``, ``valid``
    ``(B, N, H)``, ``ppos``, ``pdir`` ``(B, L, S, 2)``, ``ptype`` ``(B, L)``, ``pvalid``
    ``(B, L, S)`` and ``future`` ``(B, T, 2)``; everything starts zero (padding).
    """

    pos: FloatArray
    head: FloatArray
    vel: FloatArray
    size: FloatArray
    kind: FloatArray
    valid: FloatArray
    ppos: FloatArray
    pdir: FloatArray
    ptype: FloatArray
    pvalid: FloatArray
    future: FloatArray

    @classmethod
    def zeros(cls, b: int, n: int, h: int, t: int, lines: int, points: int) -> _BatchArrays:
        """All-padding arrays of ``b`` samples, ``n`` agents, ``h`` + ``t`` steps, map slots."""
        return cls(
            pos=np.zeros((b, n, h, 2)),
            head=np.zeros((b, n, h)),
            vel=np.zeros((b, n, h, 2)),
            size=np.zeros((b, n, 2)),
            kind=np.zeros((b, n), dtype=np.int64),
            valid=np.zeros((b, n, h), dtype=bool),
            ppos=np.zeros((b, lines, points, 2)),
            pdir=np.zeros((b, lines, points, 2)),
            ptype=np.zeros((b, lines), dtype=np.int64),
            pvalid=np.zeros((b, lines, points), dtype=bool),
            future=np.zeros((b, t, 2)),
        )

    def place_target(
        self, b: int, curvature: float, speed: float, t_hist: FloatArray, t_fut: FloatArray
    ) -> None:
        """Agent 0 of sample ``b``: at the origin at step 0, heading +x along the right lane.

        A 4.5 m x 2 m vehicle at constant ``speed`` (m/s), valid over its whole history; its
        future at times ``t_fut`` is the ground truth.
        """
        xy, yaw = _arc(speed * t_hist, curvature, 0.0)
        self.pos[b, 0], self.head[b, 0] = xy, yaw
        self.vel[b, 0] = speed * np.stack([np.cos(yaw), np.sin(yaw)], -1)
        self.size[b, 0] = (4.5, 2.0)
        self.valid[b, 0] = True
        self.future[b] = _arc(speed * t_fut, curvature, 0.0)[0]

    def place_other(
        self, rng: np.random.Generator, b: int, i: int, curvature: float, t_hist: FloatArray
    ) -> None:
        """Agent ``i`` of sample ``b``: a random vehicle (80 %) or other agent on either lane.

        Draws its lane, arc length at the current step (-25 to 40 m), speed (3-12 m/s), size
        and type, and the history step it appears at (in the first half of the history).
        """
        lane = float(rng.integers(0, 2)) * _LANE_WIDTH
        s0 = float(rng.uniform(-25.0, 40.0))
        v = float(rng.uniform(3.0, 12.0))
        xy, yaw = _arc(s0 + v * t_hist, curvature, lane)
        self.pos[b, i], self.head[b, i] = xy, yaw
        self.vel[b, i] = v * np.stack([np.cos(yaw), np.sin(yaw)], -1)
        self.size[b, i] = (rng.uniform(3.8, 5.2), rng.uniform(1.7, 2.1))
        self.kind[b, i] = _VEHICLE if rng.random() < 0.8 else _OTHER_AGENT
        h = self.valid.shape[2]
        self.valid[b, i, int(rng.integers(0, max(1, h // 2))) :] = True

    def clear_invalid(self, b: int) -> None:
        """Zero the states of sample ``b`` at its invalid steps (padding holds zeros)."""
        invalid = ~self.valid[b]
        self.pos[b][invalid] = 0.0
        self.head[b][invalid] = 0.0
        self.vel[b][invalid] = 0.0

    def place_road(
        self, b: int, curvature: float, point_spacing: float
    ) -> tuple[FloatArray, list[FloatArray]]:
        """The map polylines of sample ``b``: lane centres at 0 and +w, edges at -w/2 and 3w/2.

        Each line runs from 40 m behind to 110 m ahead every ``point_spacing`` metres, cut into
        pieces of ``S`` points (consecutive pieces share an end point); the ``L`` pieces
        nearest the origin are kept, nearest first.

        Returns:
            ``(ring, lanes)``: the road band as one ring, and the two lane centrelines.
        """
        lcount, spts = self.ptype.shape[1], self.pvalid.shape[2]
        s_line = np.arange(-40.0, 110.0 + 1e-9, point_spacing)
        pieces: list[tuple[float, FloatArray, FloatArray, int]] = []
        lines: dict[float, FloatArray] = {}
        for lateral, ptid in (
            (0.0, _LANE),
            (_LANE_WIDTH, _LANE),
            (-_LANE_WIDTH / 2, _EDGE),
            (1.5 * _LANE_WIDTH, _EDGE),
        ):
            xy, yaw = _arc(s_line, curvature, lateral)
            lines[lateral] = xy
            d = np.stack([np.cos(yaw), np.sin(yaw)], -1)
            for start in range(0, len(xy) - 1, spts - 1):
                chunk = slice(start, start + spts)
                dist = float(np.linalg.norm(xy[chunk], axis=-1).min())
                pieces.append((dist, xy[chunk], d[chunk], ptid))
        pieces.sort(key=lambda p: p[0])
        for j, (_, xy, d, ptid) in enumerate(pieces[:lcount]):
            k = len(xy)
            self.ppos[b, j, :k], self.pdir[b, j, :k] = xy, d
            self.ptype[b, j], self.pvalid[b, j, :k] = ptid, True
        ring = np.concatenate([lines[-_LANE_WIDTH / 2], lines[1.5 * _LANE_WIDTH][::-1]])
        return ring, [lines[0.0], lines[_LANE_WIDTH]]

    def to_batch(
        self,
        rings: list[list[FloatArray]],
        lanes: list[list[FloatArray]],
        dtype: torch.dtype,
        seed: int,
    ) -> AgentBatch:
        """The :class:`AgentBatch` of these arrays (floats in ``dtype``) with its maps."""

        def f(a: FloatArray) -> Tensor:
            return torch.as_tensor(a, dtype=dtype)

        b_, t_ = self.future.shape[:2]
        return AgentBatch(
            agent_position=f(self.pos),
            agent_heading=f(self.head),
            agent_velocity=f(self.vel),
            agent_size=f(self.size),
            agent_type=torch.as_tensor(self.kind),
            agent_valid=torch.as_tensor(self.valid),
            polyline_position=f(self.ppos),
            polyline_direction=f(self.pdir),
            polyline_type=torch.as_tensor(self.ptype),
            polyline_valid=torch.as_tensor(self.pvalid),
            future=f(self.future),
            future_valid=torch.ones(b_, t_, dtype=torch.bool),
            area=DrivableArea.from_rings(rings, dtype=dtype),
            centerlines=Centerlines.from_polylines(lanes, dtype=dtype),
            origin=torch.zeros(b_, 2, dtype=dtype),
            yaw=torch.zeros(b_, dtype=dtype),
            scenario_id=tuple(f"synthetic-{seed}-{b}" for b in range(b_)),
            track_id=("target",) * b_,
        )
