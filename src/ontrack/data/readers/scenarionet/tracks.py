"""ScenarioNet tracks -> :class:`~ontrack.data.scene.Tracks`.

Each ``scenario["tracks"][id]`` has a ``type`` and a ``state`` with position ``(T, 2|3)``
(elevation dropped), heading ``(T,)``, velocity ``(T, 2)``, valid ``(T,)`` and length / width
``(T,)`` or ``(T, 1)``. A type that is an :class:`~ontrack.data.scene.ObjectType` value becomes
that type, any other ``OTHER``. A missing length or width is NaN at the valid steps, which are
counted (``missing_size``); a non-finite position, heading or velocity at a valid step
invalidates the step (``nan_<field>``) or raises, by
:attr:`~ontrack.data.readers.scenarionet.options.ScenarioNetOptions.nan_policy`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._tracks import TrackArrays
from ontrack.data.readers.scenarionet.loading import field_of, float_array, per_step_array
from ontrack.data.readers.scenarionet.options import ScenarioNetOptions
from ontrack.data.scene import BoolArray, FloatArray, ObjectType, Tracks
from ontrack.geometry.frames import wrap_angle

__all__ = ["convert_tracks"]

_OBJECT_TYPE_MAP = {t.value: t for t in ObjectType}


def convert_tracks(
    raw: Mapping[str, Any], path: Path, length: int, options: ScenarioNetOptions
) -> tuple[Tracks, tuple[str, ...], Counter[str]]:
    """Convert ``raw["tracks"]`` (see the module docs) on a ``length``-step grid.

    Each track's fields are checked and gathered in file order; the validity, NaN repairs and
    zeroing then run on all tracks at once (element-wise, so each value is the one the track
    would get alone), and errors and repair counts come out as a track-by-track pass gives
    them.

    Returns:
        ``(tracks, raw_types, repairs)``: the tracks in file order, each track's own type
        string, and the repair counts.

    Raises:
        DataFormatError: a missing key, a wrong shape, or (``nan_policy="raise"``) a
            non-finite value at a valid step, naming the field (the first in file order).
    """
    tracks_raw = field_of(raw, "tracks", path, "")
    if not isinstance(tracks_raw, Mapping):
        raise DataFormatError(path, "tracks", "a dict of tracks", type(tracks_raw).__name__)
    ids = tuple(str(k) for k in tracks_raw)
    fields = _TrackFields.empty(len(ids), length)
    for i, (tid, tr) in enumerate(tracks_raw.items()):
        try:
            fields.read(i, tid, tr, path)
        except DataFormatError:
            if options.nan_policy == "raise":  # a NaN of an earlier track comes first
                fields.raise_first_nan(ids[:i], path)
            raise
    if options.nan_policy == "raise":
        fields.raise_first_nan(ids, path)
    arrays, repairs = fields.repaired()
    return arrays.to_tracks(ids, fields.types), tuple(fields.raw_types), repairs


_NAN_FIELDS = ("position", "heading", "velocity")


@dataclass
class _TrackFields:
    """The checked per-step fields of every track, stacked, before validity and repairs.

    Attributes:
        position: ``(A, T, 2)``; heading: ``(A, T)``; velocity: ``(A, T, 2)``.
        valid: ``(A, T)`` the stored validity (``> 0.5``).
        size: ``(A, T, 2)`` length and width, NaN where the track lacks the field.
        missing: ``(A, 2)`` whether the track lacks its length, its width.
        types: per track its :class:`~ontrack.data.scene.ObjectType`; raw_types: as stored.
    """

    position: FloatArray
    heading: FloatArray
    velocity: FloatArray
    valid: BoolArray
    size: FloatArray
    missing: BoolArray
    types: list[str] = field(default_factory=list)
    raw_types: list[str] = field(default_factory=list)

    @classmethod
    def empty(cls, num_agents: int, length: int) -> _TrackFields:
        """Room for ``num_agents`` tracks of ``length`` steps."""
        return cls(
            position=np.empty((num_agents, length, 2)),
            heading=np.empty((num_agents, length)),
            velocity=np.empty((num_agents, length, 2)),
            valid=np.empty((num_agents, length), dtype=bool),
            size=np.full((num_agents, length, 2), np.nan),
            missing=np.zeros((num_agents, 2), dtype=bool),
        )

    def read(self, i: int, tid: Any, tr: Any, path: Path) -> None:
        """Check track ``tid`` (the ``i``-th) and store its fields.

        Raises:
            DataFormatError: a missing key or a wrong shape, naming the field.
        """
        length = self.heading.shape[1]
        where = f"tracks['{tid}']"
        raw_type = str(field_of(tr, "type", path, where))
        self.raw_types.append(raw_type)
        self.types.append(_OBJECT_TYPE_MAP.get(raw_type, ObjectType.OTHER))
        st = field_of(tr, "state", path, where)
        sw = f"{where}.state"
        p = float_array(
            field_of(st, "position", path, sw), path, f"{sw}.position", [(length, None)]
        )
        if p.shape[1] not in (2, 3):
            raise DataFormatError(path, f"{sw}.position", f"shape ({length}, 2|3)", str(p.shape))
        h = per_step_array(field_of(st, "heading", path, sw), path, f"{sw}.heading", length)
        v = float_array(field_of(st, "velocity", path, sw), path, f"{sw}.velocity", [(length, 2)])
        ok = per_step_array(field_of(st, "valid", path, sw), path, f"{sw}.valid", length) > 0.5
        self.position[i], self.heading[i], self.velocity[i], self.valid[i] = p[:, :2], h, v, ok
        for k, key in enumerate(("length", "width")):
            if key in st:
                self.size[i, :, k] = per_step_array(st[key], path, f"{sw}.{key}", length)
            else:
                self.missing[i, k] = True

    def _non_finite(self) -> tuple[list[BoolArray], BoolArray]:
        """The valid steps each field of :data:`_NAN_FIELDS` invalidates, and what stays valid.

        Returns:
            ``(bad, valid)``: per field the ``(A, T)`` steps it invalidates (each field sees
            the validity the previous ones left), and the ``(A, T)`` validity left at the end.
        """
        ok = self.valid
        bad = []
        for arr in (self.position, self.heading[..., None], self.velocity):
            b = ok & ~np.isfinite(arr).all(-1)
            bad.append(b)
            ok = ok & ~b
        return bad, ok

    def raise_first_nan(self, ids: Sequence[str], path: Path) -> None:
        """Raise for the first non-finite value at a valid step among the tracks ``ids``.

        Raises:
            DataFormatError: naming the track, field and step (track by track, fields in the
                order of :data:`_NAN_FIELDS`).
        """
        bad, _ = self._non_finite()
        per_track = np.stack([b[: len(ids)].any(1) for b in bad], axis=1)
        if not per_track.any():
            return
        i = int(np.flatnonzero(per_track.any(1))[0])
        f = int(np.flatnonzero(per_track[i])[0])
        step = int(np.flatnonzero(bad[f][i])[0])
        raise DataFormatError(
            path,
            f"tracks['{ids[i]}'].state.{_NAN_FIELDS[f]}",
            "finite values at valid steps",
            f"NaN at step {step}",
        )

    def repaired(self) -> tuple[TrackArrays, Counter[str]]:
        """The track arrays (non-finite steps invalid, invalid steps zero) and the repairs.

        Repairs: ``missing_size`` (valid steps of each missing length or width) and
        ``nan_<field>``, keyed in the order a track-by-track pass first meets them.
        """
        bad, ok = self._non_finite()
        stored_valid = self.valid.sum(1)
        counts = [int((self.missing.sum(1) * stored_valid).sum())]
        counts += [int(b.sum()) for b in bad]
        seen = np.stack([self.missing.any(1), *(b.any(1) for b in bad)], axis=1)
        keys = ["missing_size", *(f"nan_{name}" for name in _NAN_FIELDS)]
        first = [(int(np.argmax(seen[:, k])), k) for k in range(len(keys)) if seen[:, k].any()]
        repairs: Counter[str] = Counter()
        for _, k in sorted(first):
            repairs[keys[k]] = counts[k]
        arrays = TrackArrays(
            position=np.where(ok[..., None], self.position, 0.0),
            heading=np.where(ok, wrap_angle(np.where(ok, self.heading, 0.0)), 0.0),
            velocity=np.where(ok[..., None], self.velocity, 0.0),
            size=np.where(ok[..., None], self.size, 0.0),
            valid=ok,
        )
        return arrays, repairs
