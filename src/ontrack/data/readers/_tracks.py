"""Track arrays while a reader fills them, shared by the readers.

Shapes as in :class:`~ontrack.data.scene.Tracks`: ``A`` tracks on ``T`` steps.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ontrack.data.scene import BoolArray, FloatArray, Tracks
from ontrack.geometry.frames import wrap_angle

__all__ = ["TrackArrays"]


@dataclass
class TrackArrays:
    """The mutable arrays of :class:`~ontrack.data.scene.Tracks` before the ids and types.

    Attributes:
        position: ``(A, T, 2)`` world positions in metres.
        heading: ``(A, T)`` yaw in radians.
        velocity: ``(A, T, 2)`` world velocity in m/s.
        size: ``(A, T, 2)`` box length and width in metres.
        valid: ``(A, T)`` observation mask.
    """

    position: FloatArray
    heading: FloatArray
    velocity: FloatArray
    size: FloatArray
    valid: BoolArray

    @classmethod
    def zeros(cls, num_agents: int, num_steps: int) -> TrackArrays:
        """Float64 zeros and an all-False mask for ``A = num_agents``, ``T = num_steps``."""
        return cls(
            position=np.zeros((num_agents, num_steps, 2)),
            heading=np.zeros((num_agents, num_steps)),
            velocity=np.zeros((num_agents, num_steps, 2)),
            size=np.zeros((num_agents, num_steps, 2)),
            valid=np.zeros((num_agents, num_steps), dtype=bool),
        )

    def invalidate_non_finite(self, check_velocity: bool = True) -> int:
        """Mark steps with a non-finite state invalid, zero invalid steps, wrap the headings.

        A step is non-finite when its position, heading or (with ``check_velocity``) velocity
        holds a NaN or infinity. Position, heading and (with ``check_velocity``) velocity are
        zeroed at every invalid step; ``size`` is left to the caller. Headings at valid steps
        are wrapped to (-pi, pi].

        Args:
            check_velocity: False when the velocities are derived later from the positions.

        Returns:
            The number of steps marked valid that were made invalid.
        """
        finite = np.isfinite(self.position).all(-1) & np.isfinite(self.heading)
        if check_velocity:
            finite &= np.isfinite(self.velocity).all(-1)
        count = int((self.valid & ~finite).sum())
        self.valid &= finite
        self.position[~self.valid] = 0.0
        self.heading[~self.valid] = 0.0
        if check_velocity:
            self.velocity[~self.valid] = 0.0
        self.heading = np.where(self.valid, wrap_angle(self.heading), 0.0)
        return count

    def to_tracks(self, ids: Iterable[str], object_type: Iterable[str]) -> Tracks:
        """The :class:`~ontrack.data.scene.Tracks` of these arrays (not copied)."""
        return Tracks(
            ids=tuple(ids),
            object_type=tuple(object_type),
            position=self.position,
            heading=self.heading,
            velocity=self.velocity,
            size=self.size,
            valid=self.valid,
        )
