"""The compact shard columns (format 5): exact codecs of the per-sample fields.

Every codec restores the sample bit for bit; the writer decodes each sample again and falls back
to a plainer codec for a column where anything differs (see
:func:`~ontrack.data.cache.shards.samples_to_arrays`). This module holds what the writer
(:mod:`~ontrack.data.cache.compact_encode`) and the loader
(:mod:`~ontrack.data.cache.compact_decode`, its loops in ``_kernels``) share. Codecs:

- **bits**: boolean fields as ``np.packbits`` rows (``<name>@bits``).
- **int8**: integer fields whose values fit, restored to the schema's dtype (``<name>@int8``).
- **masked**: floating fields whose entries outside their mask (:data:`MASKED_BY`) are all
  ``+0.0``: only the entries inside are kept, in row-major order (``<name>@masked``, offsets
  ``<mask>@offsets``).
- **map rows, world referenced**: the map pieces of a sample (:data:`MAP_GROUPS`: its polyline
  points, centreline points, map boundary edges) are rows of its scene's world-frame map
  (:class:`~ontrack.data.samples.SceneContext`), cut and moved into the agent frame. Samples of
  one recording share most of them, so the shard stores each world row once (``<group>@world<j>``
  columns, float32 where that is exact, else float64) and each sample runs of row indices
  (``<group>@run_start``, ``@run_length``, ``@run_offsets``); loading applies the sample's
  agent-frame transform, the one extraction applies (in float64, then rounded to float32).
- **map rows, inline**: the agent-frame rows themselves (``<group>@inline``, offsets), chosen
  per shard and group when it is smaller (a scene with a single sample shares nothing) or when
  some sample has no context or a row not found in its context.
- **run ids**: ``centerline_polyline`` (runs numbered from 0) as the packed flags of run starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ontrack.data.cache import _kernels
from ontrack.data.samples import AgentSample, SceneContext
from ontrack.geometry.frames import agent_frame_transform

Arrays = dict[str, NDArray[Any]]

#: Floating field -> the boolean field outside of which its entries are zero.
MASKED_BY = {
    "agent_position": "agent_valid",
    "agent_heading": "agent_valid",
    "agent_velocity": "agent_valid",
    "future": "future_valid",
    "polyline_position": "polyline_valid",
    "polyline_direction": "polyline_valid",
}


def frame_parameters(
    origin: NDArray[np.float64],
    yaw: NDArray[np.float64],
    rotation: NDArray[np.float64] | None = None,
    translation: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The ``(b, 11)`` agent-frame parameters of samples, as extraction applies them.

    Columns (:mod:`._kernels`): the origin, ``math.cos(yaw)``, ``math.sin(yaw)`` (the scalars
    of :func:`~ontrack.geometry.frames.rotate`), then the rotation and translation of
    :func:`~ontrack.geometry.frames.agent_frame_transform` (torch's sines and cosines, which
    the map boundary's transform uses; computed here when None: the shard stores them, since
    they may differ from ``math``'s in the last bit), then the yaw.

    Args:
        origin: ``(b, 2)`` world origins.
        yaw: ``(b,)`` headings, radians.
        rotation: ``(b, 2, 2)``, or None.
        translation: ``(b, 2)``, or None.
    """
    origin = np.asarray(origin, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    if rotation is None or translation is None:
        r, t = agent_frame_transform(torch.as_tensor(origin), torch.as_tensor(yaw))
        rotation, translation = r.numpy(), t.numpy()
    trig = np.array([[math.cos(y), math.sin(y)] for y in yaw.tolist()], dtype=np.float64)
    parts = [origin, trig.reshape(-1, 2), rotation.reshape(-1, 4), translation.reshape(-1, 2)]
    return np.concatenate([*parts, yaw[:, None]], axis=1)


@dataclass(frozen=True)
class MapGroup:
    """Map rows of a sample that are world rows of its scene context moved to the agent frame.

    Attributes:
        name: the group's column prefix.
        width: float32 values per row.
        kind: its :mod:`._kernels` row kind (the transform extraction applies to it).
        fields: the sample's fields the rows hold (stored by the group, not by field codecs).
        rows: the sample's agent-frame rows ``(n, width)`` float32.
        world: the context's world-frame rows ``(m, width)`` float64, None without any.
        count: the number of the sample's rows (``len(rows(sample))``, without building them).
    """

    name: str
    width: int
    kind: int
    fields: tuple[str, ...]
    rows: Callable[[AgentSample], NDArray[np.float32]]
    world: Callable[[SceneContext], NDArray[np.float64] | None]
    count: Callable[[AgentSample], int]


def _polyline_rows(s: AgentSample) -> NDArray[np.float32]:
    valid = s.polyline_valid
    return np.concatenate([s.polyline_position[valid], s.polyline_direction[valid]], axis=1)


def _centerline_rows(s: AgentSample) -> NDArray[np.float32]:
    return np.concatenate([s.centerline_points, s.centerline_yaw[:, None]], axis=1)


def _area_world(ctx: SceneContext) -> NDArray[np.float64] | None:
    return None if ctx.area is None else ctx.area.edge_arrays(0).reshape(-1, 8)


#: The map groups, in column order (as crop_polylines, crop_centerlines and crop_area_edges
#: move them: points by ``rotate(xy - origin, yaw)``, directions by ``rotate``, headings by
#: ``wrap_angle(heading - yaw)``, edges by the boundary's own transform).
MAP_GROUPS: tuple[MapGroup, ...] = (
    MapGroup(
        "polyline",
        4,
        _kernels.POLYLINE,
        ("polyline_position", "polyline_direction"),
        _polyline_rows,
        lambda ctx: np.concatenate([ctx.poly_xy, ctx.poly_dir], axis=1),
        lambda s: int(np.count_nonzero(s.polyline_valid)),
    ),
    MapGroup(
        "centerline",
        3,
        _kernels.CENTERLINE,
        ("centerline_points", "centerline_yaw"),
        _centerline_rows,
        lambda ctx: np.concatenate([ctx.centerline_xy, ctx.centerline_yaw[:, None]], axis=1),
        lambda s: len(s.centerline_points),
    ),
    MapGroup(
        "area",
        8,
        _kernels.AREA,
        ("area_edges",),
        lambda s: np.asarray(s.area_edges, dtype=np.float32).reshape(-1, 8),
        _area_world,
        lambda s: len(s.area_edges),
    ),
)


#: Field name -> its map group, for the fields a group stores.
GROUP_OF_FIELD = {name: g for g in MAP_GROUPS for name in g.fields}


def bits_equal(a: Any, b: Any) -> bool:
    """Same dtype, shape and bytes (so ``-0.0 != 0.0``, as a model would see no difference)."""
    x, y = np.asarray(a), np.asarray(b)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
