"""Cutting samples out of scenes: window and target selection, and building each sample."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from enum import StrEnum
from typing import Any

import numpy as np

from ontrack.data.samples.config import SampleConfig, SkipReason
from ontrack.data.samples.map_context import SceneContext, scene_map_kind
from ontrack.data.samples.map_coverage import has_map_coverage
from ontrack.data.samples.map_crop import (
    crop_area_edges,
    crop_centerlines,
    crop_polylines,
    within_distance,
)
from ontrack.data.samples.resample import resample_scene
from ontrack.data.samples.sample import AgentSample, make_sample_id, split_key
from ontrack.data.scene import (
    OBJECT_TYPES,
    SAMPLE_IDS_ATTRIBUTE,
    BoolArray,
    Float32Array,
    FloatArray,
    MapKind,
    ObjectType,
    Scene,
)
from ontrack.geometry.frames import rotate, to_agent, wrap_angle


def _type_id(name: str) -> int:
    """The ``agent_type`` id (index into :data:`OBJECT_TYPES`) of a type; unknown ones: OTHER."""
    return OBJECT_TYPES.index(name if name in OBJECT_TYPES else ObjectType.OTHER)


def _plain_scalar(value: Any) -> Any:
    """An extras value as a cached sample gives it back.

    Numpy scalars become Python numbers and str enum members (:class:`MapKind`) their plain
    strings; arrays stay arrays (the cache tags and restores them).
    """
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, StrEnum):
        return value.value
    return value


def _synthetic_extras(scene: Scene, target: int, origin: FloatArray, yaw: float) -> dict[str, Any]:
    mans = scene.attributes.get("maneuvers", {})
    entries = mans.get(target) if isinstance(mans, Mapping) else None
    if not entries:
        return {}
    ends = np.stack([np.asarray(e["endpoint"], dtype=np.float64)[:2] for e in entries])
    return {
        "maneuver_names": [str(e["name"]) for e in entries],
        "maneuver_endpoints": to_agent(ends, origin, np.asarray(yaw)),
        "chosen_maneuver": str(scene.attributes.get("chosen_maneuver", "")),
        "layout": str(scene.attributes.get("layout", "")),
    }


def _sample_id(scene: Scene, target: int, current: int) -> str:
    """The sample's key: the scene's own id for it (:data:`SAMPLE_IDS_ATTRIBUTE`), else made."""
    given = scene.attributes.get(SAMPLE_IDS_ATTRIBUTE)
    if isinstance(given, Mapping) and current == scene.current_index and target in given:
        return str(given[target])
    return make_sample_id(scene.scenario_id, str(scene.tracks.ids[target]), int(current))


def _make_sample(
    scene: Scene,
    ctx: SceneContext,
    target: int,
    current: int,
    area_edges: Float32Array,
    cfg: SampleConfig,
) -> AgentSample:
    """The sample of ``target`` at step ``current`` (see the package docs for its fields).

    Args:
        scene: the scene (on the sample time grid).
        ctx: the scene's map context.
        target: track index of the target; valid at ``current``.
        current: the window's current step; ``cfg.future_steps`` steps follow it in the scene.
        area_edges: the sample's cropped map boundary (:func:`crop_area_edges`).
        cfg: sample settings.
    """
    tr = scene.tracks
    origin = tr.position[target, current].astype(np.float64).copy()
    yaw = float(tr.heading[target, current])
    chosen, available = _nearest_agents(scene, target, current, origin, cfg.num_agents)
    agents = _agent_histories(scene, chosen, current, origin, yaw, cfg)
    future, future_valid = _target_future(scene, target, current, origin, yaw, cfg.future_steps)
    ppos, pdir, ptype, pvalid = crop_polylines(ctx, origin, yaw, cfg)
    cl_xy, cl_yaw, cl_id = crop_centerlines(ctx, origin, yaw, cfg.map_radius)
    extras: dict[str, Any] = {
        "sample_id": _sample_id(scene, target, current),
        "timestamp": float(scene.timestamps[current]),
        "source": scene.source,
        "map_name": scene.map_name,
        "split_key": split_key(scene),
        "current_index": int(current),
        "target_index": int(target),
        "num_agents_available": available,
        "map_kind": ctx.map_kind if len(area_edges) else MapKind.NONE,
        "history_steps_available": int(min(cfg.history_steps, current + 1)),
        "map_coverage": has_map_coverage(area_edges, cl_xy, cl_id),
    }
    if scene.source == "synthetic":
        extras.update(_synthetic_extras(scene, target, origin, yaw))
    return AgentSample(
        **agents,
        polyline_position=ppos,
        polyline_direction=pdir,
        polyline_type=ptype,
        polyline_valid=pvalid,
        future=future,
        future_valid=future_valid,
        area_edges=area_edges,
        centerline_points=cl_xy,
        centerline_yaw=cl_yaw,
        centerline_polyline=cl_id,
        origin=origin,
        yaw=yaw,
        scenario_id=scene.scenario_id,
        track_id=str(tr.ids[target]),
        extras={k: _plain_scalar(v) for k, v in extras.items()},
    )


def _nearest_agents(
    scene: Scene, target: int, current: int, origin: FloatArray, num_agents: int
) -> tuple[list[int], int]:
    """The target and its ``num_agents - 1`` nearest tracks valid at ``current``.

    Returns:
        ``(chosen, available)``: track indices, the target first and the others by distance
        from ``origin`` (ties in track order); and how many tracks (the target included) were
        valid at ``current``.
    """
    tr = scene.tracks
    valid_now = tr.valid[:, current].copy()
    valid_now[target] = False
    others = np.flatnonzero(valid_now)
    dist = np.hypot(*(tr.position[others, current] - origin).T) if len(others) else np.zeros(0)
    chosen = [target, *others[np.argsort(dist, kind="stable")][: num_agents - 1].tolist()]
    return chosen, int(len(others) + 1)


def _agent_histories(
    scene: Scene,
    chosen: list[int],
    current: int,
    origin: FloatArray,
    yaw: float,
    cfg: SampleConfig,
) -> dict[str, Any]:
    """The ``agent_*`` fields of a sample: the chosen tracks' histories in the agent frame.

    Rows beyond ``len(chosen)`` (of ``cfg.num_agents``) are padding: zero, invalid and of type
    ``OTHER``. History steps before the scene's start are invalid; invalid steps hold zeros.

    Returns:
        ``agent_position (N, H, 2)``, ``agent_heading (N, H)``, ``agent_velocity (N, H, 2)``
        float32, ``agent_size (N, 2)`` float32 (at ``current``), ``agent_type (N,)`` int64 and
        ``agent_valid (N, H)`` bool, by field name.
    """
    tr = scene.tracks
    h, n = cfg.history_steps, cfg.num_agents
    steps = np.arange(current - h + 1, current + 1)
    in_range = steps >= 0
    st = np.clip(steps, 0, None)
    rows = np.asarray(chosen)
    valid = tr.valid[rows][:, st] & in_range[None, :]
    agent_position = np.zeros((n, h, 2), dtype=np.float32)
    agent_heading = np.zeros((n, h), dtype=np.float32)
    agent_velocity = np.zeros((n, h, 2), dtype=np.float32)
    agent_size = np.zeros((n, 2), dtype=np.float32)
    agent_type = np.full(n, _type_id(ObjectType.OTHER), dtype=np.int64)
    agent_valid = np.zeros((n, h), dtype=bool)
    k = len(chosen)
    position = rotate(tr.position[rows][:, st] - origin, yaw)
    agent_position[:k] = np.where(valid[..., None], position, 0.0)
    agent_heading[:k] = np.where(valid, wrap_angle(tr.heading[rows][:, st] - yaw), 0.0)
    agent_velocity[:k] = np.where(valid[..., None], rotate(tr.velocity[rows][:, st], yaw), 0.0)
    agent_valid[:k] = valid
    agent_size[:k] = tr.size[rows, current]
    agent_type[:k] = [_type_id(tr.object_type[i]) for i in chosen]
    return {
        "agent_position": agent_position,
        "agent_heading": agent_heading,
        "agent_velocity": agent_velocity,
        "agent_size": agent_size,
        "agent_type": agent_type,
        "agent_valid": agent_valid,
    }


def _target_future(
    scene: Scene, target: int, current: int, origin: FloatArray, yaw: float, future_steps: int
) -> tuple[Float32Array, BoolArray]:
    """The target's ground truth: ``(future (T, 2) float32, future_valid (T,) bool)``.

    Agent-frame positions of the ``future_steps`` steps after ``current`` (which the scene must
    have); invalid steps hold zeros.
    """
    tr = scene.tracks
    fsteps = np.arange(current + 1, current + future_steps + 1)
    fvalid = tr.valid[target, fsteps]
    future = np.where(
        fvalid[:, None], rotate(tr.position[target, fsteps] - origin, yaw), 0.0
    ).astype(np.float32)
    return future, fvalid.astype(bool)


def _candidates(scene: Scene, cfg: SampleConfig, skipped: Counter[str]) -> list[tuple[int, int]]:
    """(target, current) pairs that pass the window and target rules; the rest are counted."""
    tr = scene.tracks
    num_t = tr.num_steps
    h, f = cfg.history_steps, cfg.future_steps
    mode = cfg.target_selection
    has_dataset = scene.current_index is not None and len(scene.target_indices) > 0
    if mode == "auto":
        mode = "dataset" if has_dataset else "moving_vehicles"
    out: list[tuple[int, int]] = []
    if mode == "dataset":
        if scene.current_index is None or len(scene.target_indices) == 0:
            skipped[SkipReason.NO_DATASET_TARGETS] += 1
            return out
        c = int(scene.current_index)
        for t in scene.target_indices.tolist():
            if not (0 <= c < num_t) or not tr.valid[t, c]:
                skipped[SkipReason.TARGET_NOT_VALID] += 1
            elif c + f > num_t - 1:
                skipped[SkipReason.FUTURE_TOO_SHORT] += 1
            elif int(tr.valid[t, c + 1 : c + f + 1].sum()) < cfg.min_valid_future_steps:
                skipped[SkipReason.NO_VALID_FUTURE] += 1
            else:
                out.append((int(t), c))
        return out
    if scene.current_index is not None:
        currents = [int(scene.current_index)]
    else:
        currents = list(range(h - 1, num_t - f, cfg.window_stride))
        if not currents:
            skipped[SkipReason.SCENE_TOO_SHORT] += 1
            return out
    vehicle = np.array([t == ObjectType.VEHICLE for t in tr.object_type], dtype=bool)
    for c in currents:
        if c + f > num_t - 1:
            skipped[SkipReason.FUTURE_TOO_SHORT] += int((tr.valid[:, c] & vehicle).sum())
            continue
        lo = max(c - h + 1, 0)
        for t in np.flatnonzero(tr.valid[:, c] & vehicle).tolist():
            full = bool(tr.valid[t, c + 1 : c + f + 1].all())
            if cfg.require_full_history:
                full = full and c - h + 1 >= 0 and bool(tr.valid[t, lo : c + 1].all())
            if not full:
                skipped[SkipReason.NOT_FULLY_OBSERVED] += 1
                continue
            d = tr.position[t, c + 1 : c + f + 1] - tr.position[t, c]
            if float(np.hypot(d[:, 0], d[:, 1]).max()) <= cfg.min_future_displacement:
                skipped[SkipReason.TOO_LITTLE_MOTION] += 1
                continue
            out.append((int(t), c))
    return out


def extract_samples(
    scene: Scene,
    config: SampleConfig | None = None,
    context: SceneContext | None = None,
) -> tuple[list[AgentSample], Counter[str]]:
    """Cut every agent-centric sample out of a scene.

    Args:
        scene: the scene (resampled to ``config.sample_rate_hz`` first when needed).
        config: sample settings; the defaults when None.
        context: a prebuilt :class:`SceneContext` of this (already resampled) scene, to share
            the world-frame map work between calls; built here when None.

    Returns:
        ``(samples, skipped)``: the samples in (window, target) order, and reason -> number of
        candidates that did not become a sample (see
        :class:`~ontrack.data.samples.SkipReason`; also ``"no dataset targets"`` when
        ``target_selection="dataset"`` meets a scene without them).
    """
    cfg = config if config is not None else SampleConfig()
    scene = resample_scene(scene, cfg.sample_rate_hz)
    skipped: Counter[str] = Counter()
    cands = _candidates(scene, cfg, skipped)
    if not cands:
        return [], skipped
    if cfg.require_drivable_area and scene_map_kind(scene) == MapKind.NONE:
        skipped[SkipReason.NO_DRIVABLE_AREA] += len(cands)
        return [], skipped
    if context is None:
        origins = np.stack([scene.tracks.position[t, c] for t, c in cands]).astype(np.float64)
        context = SceneContext.build(scene, cfg, origins)
    ctx = context
    samples: list[AgentSample] = []
    limit = cfg.max_future_centerline_distance
    dataset_mode = cfg.target_selection == "dataset" or (
        cfg.target_selection == "auto"
        and scene.current_index is not None
        and len(scene.target_indices) > 0
    )
    for t, c in cands:
        if limit is not None and not dataset_mode:
            fut = scene.tracks.position[t, c + 1 : c + cfg.future_steps + 1]
            if not within_distance(fut, ctx.centerline_xy, limit):
                skipped[SkipReason.LEAVES_MAP_COVERAGE] += 1
                continue
        origin = scene.tracks.position[t, c].astype(np.float64)
        yaw = float(scene.tracks.heading[t, c])
        edges = crop_area_edges(ctx, origin, yaw, cfg.map_radius)
        if cfg.require_drivable_area and len(edges) == 0:
            skipped[SkipReason.NO_DRIVABLE_AREA] += 1
            continue
        samples.append(_make_sample(scene, ctx, t, c, edges, cfg))
    return samples, skipped
