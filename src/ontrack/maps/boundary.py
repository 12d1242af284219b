"""Batched, padded containers for oriented map boundaries: drivable areas and road edges.

Both containers store the same thing: the edges of oriented polylines with the road on the LEFT
of every edge, plus, at each edge end, the outward *pseudo-normal* of the vertex (the sum of the
unit outward normals of the two edges meeting there). The sign of a point's signed distance then
follows from its nearest edge alone (Baerentzen and Aanaes' angle-weighted pseudo-normal rule in
2-D), which keeps every query local: cropping a map never changes the answer near its centre.

- :class:`DrivableArea` is the even-odd fill of closed rings. Rings are oriented when the area is
  built (exteriors counter-clockwise, holes clockwise, decided by how many other rings contain
  each ring), so callers may pass rings with any orientation. A self-intersecting ring (a
  bow-tie) has no single orientation that puts its fill on the left; it is replaced by the
  simple rings of its even-odd fill (:func:`~ontrack.maps.rings.even_odd_fill`) first.
- :class:`RoadEdges` are polylines whose orientation the caller fixes (road on the left); a
  polyline whose last point equals its first is closed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Self

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor

from ontrack.geometry.frames import agent_frame_transform
from ontrack.maps._container import PaddedContainer
from ontrack.maps.rings import (
    as_points,
    drop_repeats,
    even_odd_rings,
    is_simple,
    orient_rings,
    signed_area,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class _SceneEdges:
    """Edges of one scene as numpy arrays, before batching."""

    start: FloatArray
    end: FloatArray
    start_normal: FloatArray
    end_normal: FloatArray


def _polylines_edges(polylines: Sequence[FloatArray], closed: Sequence[bool]) -> _SceneEdges:
    """Edges and vertex pseudo-normals of oriented polylines (road on the left), concatenated.

    A closed polyline of ``n`` points has ``n`` edges (the last back to its first point), an
    open one ``n - 1``; a vertex's pseudo-normal is the sum of the unit outward normals of the
    edges meeting there (one edge at an open end). All polylines are computed together, each
    value by element-wise operations, so as for the polyline alone.
    """
    if not polylines:
        empty = np.zeros((0, 2))
        return _SceneEdges(empty, empty, empty, empty)
    sizes = np.array([len(p) for p in polylines], dtype=np.int64)
    is_closed = np.asarray(closed, dtype=bool)
    edges = np.where(is_closed, sizes, sizes - 1)
    points = np.concatenate(polylines)
    first_point = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    first_edge = np.concatenate([[0], np.cumsum(edges)[:-1]])
    owner = np.repeat(np.arange(len(polylines)), edges)
    j = np.arange(len(owner)) - first_edge[owner]  # the edge's place in its polyline
    n, wraps = edges[owner], is_closed[owner]
    start = points[first_point[owner] + j]
    end = points[first_point[owner] + np.where(wraps, (j + 1) % np.maximum(n, 1), j + 1)]
    direction = end - start
    length = np.linalg.norm(direction, axis=1, keepdims=True)
    unit = direction / length
    normal = np.stack([unit[:, 1], -unit[:, 0]], axis=1)  # outward = right of the direction
    # neighbouring edges in the polyline (around a closed one), -1 at an open end
    previous = np.where(
        j > 0, first_edge[owner] + j - 1, np.where(wraps, first_edge[owner] + n - 1, -1)
    )
    following = np.where(
        j < n - 1, first_edge[owner] + j + 1, np.where(wraps, first_edge[owner], -1)
    )
    # (each sum computed for every edge, kept where the neighbour exists: the same sums)
    start_normal = np.where(
        (previous >= 0)[:, None], normal + normal[np.maximum(previous, 0)], normal
    )
    end_normal = np.where(
        (following >= 0)[:, None], normal + normal[np.maximum(following, 0)], normal
    )
    return _SceneEdges(start, end, start_normal, end_normal)


@dataclass(frozen=True)
class OrientedBoundary(PaddedContainer):
    """Padded batch of oriented edges (road on the left) with vertex pseudo-normals.

    Attributes:
        start: ``(B, E, 2)`` edge starts, metres.
        end: ``(B, E, 2)`` edge ends.
        start_normal: ``(B, E, 2)`` outward pseudo-normal of the start vertex (not normalised).
        end_normal: ``(B, E, 2)`` outward pseudo-normal of the end vertex.
        mask: ``(B, E)`` True for real edges; padding is never given sentinel coordinates.
    """

    start: Tensor
    end: Tensor
    start_normal: Tensor
    end_normal: Tensor
    mask: Tensor

    @property
    def num_edges(self) -> Tensor:
        """``(B,)`` number of real edges per scene."""
        return self.mask.sum(1)

    @property
    def has_edges(self) -> Tensor:
        """``(B,)`` True for scenes with at least one edge."""
        return self.mask.any(1)

    def crop(self, center: Tensor | ArrayLike, radius: float) -> Self:
        """Keep the edges that come within ``radius`` of each scene's ``center``.

        Every query at a point ``p`` with ``|p - center| + |phi(p)| <= radius`` (``phi`` the
        signed distance) returns exactly what it returns on the uncropped map, because the
        nearest edge of such a point is kept and signs depend on the nearest edge only.

        Args:
            center: ``(B, 2)`` crop centres.
            radius: crop radius in metres (> 0).

        Returns:
            A new container, compacted to the largest kept edge count.
        """
        if radius <= 0:
            raise ValueError(f"radius: expected a positive number, got {radius}")
        centre = torch.as_tensor(center, dtype=self.dtype, device=self.device)
        if centre.shape != (self.batch_size, 2):
            raise ValueError(
                f"center: expected shape ({self.batch_size}, 2), got {tuple(centre.shape)}"
            )
        from ontrack.geometry.segments import squared_distance_to_segments

        dist_sq = squared_distance_to_segments(centre.unsqueeze(1), self.start, self.end)
        keep = self.mask & (dist_sq <= radius * radius)
        return self._compact(keep)

    def transform(self, rotation: Tensor, translation: Tensor) -> Self:
        """Apply ``x -> rotation @ x + translation`` per scene.

        Args:
            rotation: ``(B, 2, 2)`` rotation matrices (proper rotations keep the road on the left;
                a reflection would flip every sign and is rejected).
            translation: ``(B, 2)``.
        """
        det = torch.linalg.det(rotation.to(torch.float64))
        if bool((det <= 0).any()):
            raise ValueError("rotation: expected proper rotations (determinant > 0)")
        return self._moved(rotation, translation)

    def _moved(self, rotation: Tensor, translation: Tensor) -> Self:
        """:meth:`transform` without the check that the rotations are proper."""
        rot = rotation.to(self.dtype)
        shift = translation.to(self.dtype).unsqueeze(1)

        def apply(t: Tensor) -> Tensor:
            return t @ rot.transpose(1, 2)

        return replace(
            self,
            start=apply(self.start) + shift,
            end=apply(self.end) + shift,
            start_normal=apply(self.start_normal),
            end_normal=apply(self.end_normal),
        )

    def to_agent_frame(self, origin: Tensor, yaw: Tensor) -> Self:
        """Express the map in agent frames (origin ``(B, 2)``, +x along ``yaw`` ``(B,)``)."""
        rotation, translation = agent_frame_transform(origin.to(self.dtype), yaw.to(self.dtype))
        return self._moved(rotation, translation)  # proper by construction: no determinant

    @classmethod
    def _from_scene_edges(
        cls, scenes: Sequence[_SceneEdges], dtype: torch.dtype, device: torch.device | str | None
    ) -> Self:
        batch = len(scenes)
        width = max((len(s.start) for s in scenes), default=0)

        def pad(arrays: list[FloatArray]) -> Tensor:
            out = np.zeros((batch, width, 2))
            for i, array in enumerate(arrays):
                out[i, : len(array)] = array
            return torch.as_tensor(out, dtype=dtype, device=device)

        mask = torch.zeros(batch, width, dtype=torch.bool, device=device)
        for i, scene in enumerate(scenes):
            mask[i, : len(scene.start)] = True
        return cls(
            start=pad([s.start for s in scenes]),
            end=pad([s.end for s in scenes]),
            start_normal=pad([s.start_normal for s in scenes]),
            end_normal=pad([s.end_normal for s in scenes]),
            mask=mask,
        )

    def edge_arrays(self, index: int) -> FloatArray:
        """Real edges of one scene as a numpy ``(E_i, 4, 2)`` array, for caches and collation.

        Rows are ``[start, end, start_normal, end_normal]``; :meth:`from_edge_arrays` inverts it.
        """
        keep = self.mask[index].cpu().numpy()
        parts = [self.start, self.end, self.start_normal, self.end_normal]
        stacked = torch.stack([t[index] for t in parts], 1).detach().cpu().double().numpy()
        return np.asarray(np.compress(keep, stacked, axis=0), dtype=np.float64)  # (stacked[keep])

    @classmethod
    def from_edge_arrays(
        cls,
        arrays: Sequence[ArrayLike],
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> Self:
        """Batch per-scene ``(E_i, 4, 2)`` arrays written by :meth:`edge_arrays`.

        Raises:
            ValueError: naming ``arrays[b]`` for a wrong shape or non-finite values.
        """
        scenes = []
        for b, value in enumerate(arrays):
            array = np.asarray(value, dtype=np.float64)
            if array.size == 0:
                array = array.reshape(0, 4, 2)
            if array.ndim != 3 or array.shape[1:] != (4, 2):
                raise ValueError(f"arrays[{b}]: expected shape (E, 4, 2), got {array.shape}")
            if not np.isfinite(array).all():
                raise ValueError(f"arrays[{b}]: contains NaN or infinite values")
            scenes.append(_SceneEdges(array[:, 0], array[:, 1], array[:, 2], array[:, 3]))
        return cls._from_scene_edges(scenes, dtype, device)

    def scene_edges(self, index: int) -> tuple[FloatArray, FloatArray]:
        """Real edges of one scene as numpy ``(E_i, 2)`` starts and ends (for plots and tests)."""
        keep = self.mask[index].cpu().numpy()
        return (
            self.start[index].detach().cpu().double().numpy()[keep],
            self.end[index].detach().cpu().double().numpy()[keep],
        )


class DrivableArea(OrientedBoundary):
    """Drivable area per scene: the even-odd fill of closed rings (holes are just rings)."""

    @classmethod
    def from_rings(
        cls,
        rings: Sequence[Sequence[ArrayLike]],
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> Self:
        """Build from rings given per scene.

        Args:
            rings: list over the batch of lists of ``(N_i, 2)`` array-likes. A ring may repeat its
                first point at the end (closing is implied otherwise) and may have either
                orientation. Consecutive duplicate points (zero-length edges) are removed. A ring
                that crosses or touches itself is filled even-odd
                (:func:`~ontrack.maps.rings.even_odd_fill`).
                Rings must not cross each other; they may touch. A scene may have no rings: its
                area is empty and queries on it report ``valid=False``.
            dtype: floating dtype of the tensors.
            device: device of the tensors.

        Raises:
            ValueError: naming ``rings[b][k]`` for non-finite coordinates, a wrong shape, fewer
                than 3 distinct points or zero area.
        """
        if isinstance(rings, np.ndarray | Tensor):
            raise ValueError("rings: expected a list over the batch of lists of (N, 2) arrays")
        scenes = []
        for b, scene_rings in enumerate(rings):
            if isinstance(scene_rings, np.ndarray | Tensor):
                raise ValueError(f"rings[{b}]: expected a list of (N, 2) arrays, got an array")
            cleaned = []
            for k, ring in enumerate(scene_rings):
                name = f"rings[{b}][{k}]"
                points = drop_repeats(as_points(ring, name), closed=True)
                if len(points) < 3:
                    raise ValueError(
                        f"{name}: expected at least 3 distinct points, got {len(points)}"
                    )
                cleaned.append((name, points))
            simple = is_simple([points for _, points in cleaned])
            kept = []
            for (name, points), simple_ring in zip(cleaned, simple, strict=True):
                parts = [points] if simple_ring else even_odd_rings(points)
                if not parts or all(abs(signed_area(p)) <= 1e-12 for p in parts):
                    raise ValueError(f"{name}: ring has zero area")
                kept.extend(parts)
            oriented = orient_rings(kept)
            scenes.append(_polylines_edges(oriented, [True] * len(oriented)))
        return cls._from_scene_edges(scenes, dtype, device)

    @classmethod
    def from_shapely(
        cls,
        geometries: Sequence[Any],
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> Self:
        """Build from shapely geometry per scene.

        Args:
            geometries: list over the batch; each item is a Polygon, MultiPolygon,
                GeometryCollection, or a list of polygons. Overlapping polygons are unioned first
                (parity over overlapping rings would mark the overlap as off-road); invalid
                geometry is repaired with ``make_valid``.
            dtype: floating dtype of the tensors.
            device: device of the tensors.
        """
        import shapely
        from shapely.geometry import MultiPolygon, Polygon
        from shapely.geometry.polygon import orient

        scenes = []
        for b, geometry in enumerate(geometries):
            if isinstance(geometry, list | tuple):
                geometry = shapely.unary_union([shapely.make_valid(g) for g in geometry])
            elif not geometry.is_valid:
                geometry = shapely.make_valid(geometry)
            if isinstance(geometry, Polygon):
                polygons = [geometry]
            elif isinstance(geometry, MultiPolygon):
                polygons = list(geometry.geoms)
            elif hasattr(geometry, "geoms"):
                polygons = [
                    p
                    for g in geometry.geoms
                    for p in (g.geoms if isinstance(g, MultiPolygon) else [g])
                    if isinstance(p, Polygon)
                ]
            else:
                raise ValueError(
                    f"geometries[{b}]: expected a shapely (Multi)Polygon, "
                    f"got {type(geometry).__name__}"
                )
            parts = []
            for polygon in polygons:
                if polygon.is_empty:
                    continue
                polygon = orient(polygon, sign=1.0)
                for ring in [polygon.exterior, *polygon.interiors]:
                    points = drop_repeats(np.asarray(ring.coords, dtype=np.float64)[:, :2], True)
                    if len(points) >= 3:
                        parts.append(points)
            scenes.append(_polylines_edges(parts, [True] * len(parts)))
        return cls._from_scene_edges(scenes, dtype, device)


class RoadEdges(OrientedBoundary):
    """Oriented road-edge polylines (road on the left), for maps without drivable polygons."""

    @classmethod
    def from_polylines(
        cls,
        polylines: Sequence[Sequence[ArrayLike]],
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> Self:
        """Build from polylines given per scene.

        Args:
            polylines: list over the batch of lists of ``(N_i, 2)`` array-likes, each oriented
                with the road on its left. A polyline whose last point equals its first is a
                closed ring. Consecutive duplicate points are removed. Beyond the ends of an open
                polyline the side is taken from its end edge's own line.
            dtype: floating dtype of the tensors.
            device: device of the tensors.

        Raises:
            ValueError: naming ``polylines[b][k]`` for non-finite coordinates, a wrong shape or
                fewer than 2 distinct points.
        """
        scenes = []
        for b, scene_lines in enumerate(polylines):
            parts, closed_parts = [], []
            for k, line in enumerate(scene_lines):
                name = f"polylines[{b}][{k}]"
                points = as_points(line, name)
                closed = len(points) > 3 and bool(np.all(points[0] == points[-1]))
                points = drop_repeats(points, closed)
                if len(points) < (3 if closed else 2):
                    raise ValueError(f"{name}: expected at least 2 distinct points")
                parts.append(points)
                closed_parts.append(closed)
            scenes.append(_polylines_edges(parts, closed_parts))
        return cls._from_scene_edges(scenes, dtype, device)
