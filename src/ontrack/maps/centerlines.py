"""Batched, padded lane centrelines: points with headings and polyline membership."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Self

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import Tensor

from ontrack.geometry.frames import (
    agent_frame_transform,
    wrap_angle,  # re-exported (ontrack.maps.wrap_angle)
)
from ontrack.maps._container import PaddedContainer
from ontrack.maps.rings import as_points


@dataclass(frozen=True)
class Centerlines(PaddedContainer):
    """Lane centrelines of a batch of scenes, intersection connectors included.

    Attributes:
        points: ``(B, N, 2)`` centreline points, metres.
        yaw: ``(B, N)`` traffic direction at each point, radians in (-pi, pi].
        polyline: ``(B, N)`` int64 index of the polyline each point belongs to (0 for padding).
        mask: ``(B, N)`` True for real points.
    """

    points: Tensor
    yaw: Tensor
    polyline: Tensor
    mask: Tensor

    @property
    def has_points(self) -> Tensor:
        """``(B,)`` True for scenes with at least one centreline point."""
        return self.mask.any(1)

    @classmethod
    def from_polylines(
        cls,
        polylines: Sequence[Sequence[ArrayLike]],
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> Self:
        """Build from polylines per scene.

        Args:
            polylines: list over the batch of lists of ``(N_i, 2)`` or ``(N_i, 3)`` arrays
                ``(x, y[, yaw])``. Without yaw, each point takes the direction of the segment
                leaving it and the last point takes the previous segment's; consecutive duplicate
                points are skipped when deriving directions. A single point without yaw is
                rejected (it has no direction).
            dtype: floating dtype of the tensors.
            device: device of the tensors.

        Raises:
            ValueError: naming ``polylines[b][k]`` for a wrong shape, non-finite values or a
                single point without yaw.
        """
        scenes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for b, lines in enumerate(polylines):
            xy_parts, yaw_parts, id_parts = [], [], []
            for k, line in enumerate(lines):
                name = f"polylines[{b}][{k}]"
                array = np.asarray(line, dtype=np.float64)
                if array.ndim != 2 or array.shape[1] not in (2, 3):
                    raise ValueError(f"{name}: expected shape (N, 2) or (N, 3), got {array.shape}")
                if len(array) == 0:
                    continue
                xy = as_points(array[:, :2], name)
                if array.shape[1] == 3:
                    if not np.isfinite(array[:, 2]).all():
                        raise ValueError(f"{name}: yaw contains NaN or infinite values")
                    yaw = np.arctan2(np.sin(array[:, 2]), np.cos(array[:, 2]))
                else:
                    yaw = polyline_directions(xy, name)
                xy_parts.append(xy)
                yaw_parts.append(yaw)
                id_parts.append(np.full(len(xy), k, dtype=np.int64))
            if xy_parts:
                scenes.append(
                    (np.concatenate(xy_parts), np.concatenate(yaw_parts), np.concatenate(id_parts))
                )
            else:
                scenes.append((np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)))
        batch = len(scenes)
        width = max((len(s[0]) for s in scenes), default=0)
        points = np.zeros((batch, width, 2))
        yaws = np.zeros((batch, width))
        ids = np.zeros((batch, width), dtype=np.int64)
        mask = np.zeros((batch, width), dtype=bool)
        for i, (xy, yaw, pid) in enumerate(scenes):
            n = len(xy)
            points[i, :n], yaws[i, :n], ids[i, :n], mask[i, :n] = xy, yaw, pid, True
        return cls(
            points=torch.as_tensor(points, dtype=dtype, device=device),
            yaw=torch.as_tensor(yaws, dtype=dtype, device=device),
            polyline=torch.as_tensor(ids, device=device),
            mask=torch.as_tensor(mask, device=device),
        )

    def crop(self, center: Tensor | ArrayLike, radius: float) -> Self:
        """Keep the points within ``radius`` of each scene's ``center`` ``(B, 2)``.

        The direction-consistency minimum at ``p`` is unchanged by the crop when
        ``|p - center| + |p - c*| <= radius`` for its minimising centreline point ``c*``.
        """
        if radius <= 0:
            raise ValueError(f"radius: expected a positive number, got {radius}")
        centre = torch.as_tensor(center, dtype=self.dtype, device=self.device)
        if centre.shape != (self.batch_size, 2):
            raise ValueError(
                f"center: expected shape ({self.batch_size}, 2), got {tuple(centre.shape)}"
            )
        keep = self.mask & ((self.points - centre.unsqueeze(1)).norm(dim=-1) <= radius)
        return self._compact(keep)

    def transform(self, rotation: Tensor, translation: Tensor) -> Self:
        """Apply the rigid motion ``x -> rotation @ x + translation`` per scene (yaw follows)."""
        rot = rotation.to(self.dtype)
        angle = torch.atan2(rot[:, 1, 0], rot[:, 0, 0]).unsqueeze(1)
        return replace(
            self,
            points=self.points @ rot.transpose(1, 2) + translation.to(self.dtype).unsqueeze(1),
            yaw=wrap_angle(self.yaw + angle),
        )

    def to_agent_frame(self, origin: Tensor, yaw: Tensor) -> Self:
        """Express in agent frames: origin ``(B, 2)``, +x along ``yaw`` ``(B,)``."""
        rotation, translation = agent_frame_transform(origin.to(self.dtype), yaw.to(self.dtype))
        return self.transform(rotation, translation)

    def segments(self) -> tuple[Tensor, Tensor, Tensor]:
        """Segments joining consecutive points of the same polyline.

        Returns:
            ``start`` ``(B, N, 2)``, ``end`` ``(B, N, 2)`` and ``has_next`` ``(B, N)``: segment
            ``i`` runs from point ``i`` to point ``i + 1`` when both belong to the same polyline;
            otherwise it is the zero-length segment at point ``i``.
        """
        nxt = torch.roll(self.points, -1, dims=1)
        nxt_id = torch.roll(self.polyline, -1, dims=1)
        nxt_mask = torch.roll(self.mask, -1, dims=1)
        has_next = self.mask & nxt_mask & (nxt_id == self.polyline)
        if has_next.shape[1] > 0:
            has_next[:, -1] = False
        end = torch.where(has_next.unsqueeze(-1), nxt, self.points)
        return self.points, end, has_next


def polyline_directions(xy: np.ndarray, name: str = "polyline") -> np.ndarray:
    """Yaw of the segment leaving each point of an ``(N, 2)`` polyline, radians.

    The last point takes the previous segment's yaw; repeated points borrow the next real
    segment's direction (else the previous one's).

    Raises:
        ValueError: naming ``name`` when the polyline has fewer than 2 distinct points.
    """
    step = np.diff(xy, axis=0)
    moving = np.any(step != 0, axis=1)
    if not moving.any():
        raise ValueError(f"{name}: a polyline without yaw needs at least 2 distinct points")
    heading = np.arctan2(step[:, 1], step[:, 0])
    # Repeated points borrow the direction of the next real segment (else of the previous one).
    idx = np.where(moving, np.arange(len(step)), len(step))
    nxt = np.minimum.accumulate(idx[::-1])[::-1]
    last_real = np.flatnonzero(moving)[-1]
    nxt = np.where(nxt >= len(step), last_real, nxt)
    seg_yaw = heading[nxt]
    return np.concatenate([seg_yaw, seg_yaw[-1:]])
