"""Scene assembly: a layout, its vehicles and their manoeuvres as one world-frame :class:`Scene`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry.polygon import orient

from ontrack.data.scene import FloatArray, MapData, ObjectType, Scene, Tracks
from ontrack.data.synthetic.config import LAYOUTS, SyntheticConfig
from ontrack.data.synthetic.roads import Layout, build_curved, build_intersection, build_straight
from ontrack.data.synthetic.vehicles import (
    Vehicle,
    layout_route,
    maneuvers_of,
    overlaps_any,
    place_target,
    random_route,
    vehicle_on,
)
from ontrack.geometry.frames import wrap_angle


def generate_scene(seed: int | None = None, config: SyntheticConfig | None = None) -> Scene:
    """Generate one synthetic scene.

    Args:
        seed: seed of the scene's ``numpy.random.Generator``; ``config.seed`` when None. The same
            seed and config always give identical arrays.
        config: generator parameters; the defaults when None.

    Returns:
        A scene with ``source="synthetic"``, ``config.num_steps`` steps at ``1 / config.dt`` Hz,
        ``current_index = config.history_steps - 1``, one target (track 0, valid at every step)
        and the attributes described in the module docstring.

    Raises:
        RuntimeError: if the target cannot be placed (only with extreme configurations).
    """
    cfg = config if config is not None else SyntheticConfig()
    seed = cfg.seed if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    t = np.arange(cfg.num_steps, dtype=np.float64) * cfg.dt
    # (the order of the draws below is part of what a seed means)
    layout = _draw_layout(rng, cfg)
    target = place_target(rng, layout, cfg, t)
    vehicles = _place_other_vehicles(rng, layout, cfg, t, target)
    maneuvers, chosen = maneuvers_of(layout, target, cfg)
    world = _WorldPose.draw(rng, cfg)
    for man in maneuvers:
        man["path"] = world.points(man["path"])
        man["endpoint"] = world.points(man["endpoint"][None, :])[0]
    center = None if layout.center is None else world.points(layout.center[None, :])[0]
    return Scene(
        scenario_id=f"synthetic_{seed}",
        source="synthetic",
        map_name=f"synthetic_{layout.name}",
        timestamps=t,
        tracks=_world_tracks(vehicles, world, cfg.num_steps),
        map=_world_map(layout, world),
        target_indices=np.array([0], dtype=np.int64),
        current_index=cfg.current_index,
        sdc_index=None,
        attributes={
            "layout": layout.name,
            "maneuvers": {0: maneuvers},
            "chosen_maneuver": chosen,
            "routes": tuple(list(veh.route.lanes) for veh in vehicles),
            "intersection_center": center,
            "lanes_per_direction": dict(layout.lanes_per_direction),
            "seed": seed,
        },
    )


def _draw_layout(rng: np.random.Generator, cfg: SyntheticConfig) -> Layout:
    """A layout of a kind drawn with ``cfg.layout_weights`` (kinds of weight 0 never drawn)."""
    names = [name for name in LAYOUTS if cfg.layout_weights.get(name, 0.0) > 0]
    weights = np.array([cfg.layout_weights[name] for name in names], dtype=np.float64)
    layout_name = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    if layout_name == "straight":
        return build_straight(rng, cfg)
    if layout_name == "curved":
        return build_curved(rng, cfg)
    return build_intersection(rng, cfg, four_way=layout_name == "four_way")


def _place_other_vehicles(
    rng: np.random.Generator,
    layout: Layout,
    cfg: SyntheticConfig,
    t: FloatArray,
    target: Vehicle,
) -> list[Vehicle]:
    """The target and up to ``cfg.num_vehicles`` (drawn) vehicles in all, the target first.

    Each try puts a vehicle on a lane drawn by length, at a random arc length and with random
    initial and desired speeds, on a random route long enough for the scene; it is kept when
    valid at the current step and clear of the vehicles kept so far. At most
    ``cfg.placement_attempts`` tries per wanted vehicle: a crowded layout gives fewer.
    """
    vehicles = [target]
    n_wanted = int(rng.integers(cfg.num_vehicles[0], cfg.num_vehicles[1] + 1))
    lengths = np.array([ln.length for ln in layout.lanes])
    horizon = cfg.speed_range[1] * cfg.num_steps * cfg.dt + 2 * cfg.edge_margin
    for _ in range((n_wanted - 1) * cfg.placement_attempts):
        if len(vehicles) >= n_wanted:
            break
        lane = int(rng.choice(len(layout.lanes), p=lengths / lengths.sum()))
        lane_len = float(lengths[lane])
        s0 = float(rng.uniform(min(cfg.edge_margin, lane_len), lane_len))
        ids = random_route(rng, layout.lanes, lane, s0 + horizon)
        route = layout_route(layout, ids, cfg)
        veh = vehicle_on(
            rng,
            route,
            s0,
            float(rng.uniform(*cfg.speed_range)),
            float(rng.uniform(*cfg.speed_range)),
            cfg,
            t,
        )
        if not veh.valid[cfg.current_index]:
            continue
        if overlaps_any(veh, vehicles, cfg):
            continue
        vehicles.append(veh)
    return vehicles


@dataclass(frozen=True)
class _WorldPose:
    """The rigid transform of a scene from its layout's frame into world coordinates.

    Attributes:
        angle: rotation, radians.
        rot: ``(2, 2)`` its rotation matrix.
        shift: ``(2,)`` translation, metres (applied after the rotation).
    """

    angle: float
    rot: FloatArray
    shift: FloatArray

    @classmethod
    def draw(cls, rng: np.random.Generator, cfg: SyntheticConfig) -> _WorldPose:
        """A random rotation (none unless ``cfg.random_rotation``) and shift (``world_offset``)."""
        angle = float(rng.uniform(-np.pi, np.pi)) if cfg.random_rotation else 0.0
        shift = rng.uniform(-cfg.world_offset, cfg.world_offset, size=2)
        c, s_ = math.cos(angle), math.sin(angle)
        return cls(angle, np.array([[c, -s_], [s_, c]]), shift)

    def points(self, xy: FloatArray) -> FloatArray:
        """``(N, 2)`` layout points in the world frame."""
        return np.asarray(xy @ self.rot.T + self.shift, dtype=np.float64)

    def poses(self, points: FloatArray) -> FloatArray:
        """``(N, 3)`` layout (x, y, yaw) rows in the world frame, yaw wrapped."""
        xy = self.points(points[:, :2])
        return np.concatenate([xy, wrap_angle(points[:, 2] + self.angle)[:, None]], axis=1)

    def rings(self, area: Any) -> list[FloatArray]:
        """The rings of a layout's drivable (Multi)Polygon in the world frame.

        Per polygon its exterior (counter-clockwise) then its holes (clockwise), closed.
        """
        rot, shift = self.rot, self.shift
        drivable = orient(
            shapely.affinity.affine_transform(
                area, [rot[0, 0], rot[0, 1], rot[1, 0], rot[1, 1], shift[0], shift[1]]
            ),
            1.0,
        )
        polygons = list(drivable.geoms) if hasattr(drivable, "geoms") else [drivable]
        rings: list[FloatArray] = []
        for poly in polygons:
            rings.append(np.asarray(poly.exterior.coords, dtype=np.float64))
            rings += [np.asarray(hole.coords, dtype=np.float64) for hole in poly.interiors]
        return rings


def _world_tracks(vehicles: list[Vehicle], world: _WorldPose, num_steps: int) -> Tracks:
    """The vehicles' states in the world frame (ids ``veh_<i>``, all vehicles).

    Steps where a vehicle is not valid hold zeros.
    """
    num_a = len(vehicles)
    position = np.zeros((num_a, num_steps, 2))
    heading = np.zeros((num_a, num_steps))
    velocity = np.zeros((num_a, num_steps, 2))
    size = np.zeros((num_a, num_steps, 2))
    valid = np.zeros((num_a, num_steps), dtype=bool)
    for i, veh in enumerate(vehicles):
        pos, yaw, vel = veh.states()
        m = veh.valid
        position[i, m] = world.points(pos[m])
        heading[i, m] = wrap_angle(yaw[m] + world.angle)
        velocity[i, m] = vel[m] @ world.rot.T
        size[i, m] = (veh.length, veh.width)
        valid[i] = m
    return Tracks(
        ids=tuple(f"veh_{i}" for i in range(num_a)),
        object_type=(ObjectType.VEHICLE,) * num_a,
        position=position,
        heading=heading,
        velocity=velocity,
        size=size,
        valid=valid,
    )


def _world_map(layout: Layout, world: _WorldPose) -> MapData:
    """The layout's map in the world frame; its road edges are the drivable rings themselves."""
    rings = world.rings(layout.drivable)
    return MapData(
        drivable_rings=tuple(rings),
        centerlines=tuple(world.poses(ln.points) for ln in layout.lanes),
        centerline_is_connector=np.array([ln.is_connector for ln in layout.lanes], dtype=bool),
        road_edges=tuple(r.copy() for r in rings),
        road_lines=tuple(world.points(line) for line in layout.road_lines),
        road_line_types=tuple(layout.road_line_types),
        crosswalks=(),
    )


def generate_scenes(
    n: int, seed: int | None = None, config: SyntheticConfig | None = None
) -> list[Scene]:
    """Generate ``n`` scenes with independent seeds derived from ``seed``.

    Scene ``i`` equals ``generate_scene(k_i, config)`` for the ``i``-th integer ``k_i`` drawn from
    ``numpy.random.SeedSequence(seed)`` (its ``scenario_id`` records ``k_i``), so any scene can be
    regenerated on its own and runs with different base seeds do not overlap.

    Args:
        n: number of scenes (>= 0).
        seed: base seed; ``config.seed`` when None.
        config: generator parameters; the defaults when None.

    Returns:
        The scenes, in order.

    Raises:
        ValueError: if ``n`` is negative.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    cfg = config if config is not None else SyntheticConfig()
    base = cfg.seed if seed is None else int(seed)
    if n == 0:
        return []
    seeds = np.random.SeedSequence(base).generate_state(n, dtype=np.uint32)
    return [generate_scene(int(k), cfg) for k in seeds]
