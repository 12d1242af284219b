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
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.readers._tracks import TrackArrays
from ontrack.data.readers.scenarionet.loading import field_of, float_array, per_step_array
from ontrack.data.readers.scenarionet.options import ScenarioNetOptions
from ontrack.data.scene import ObjectType, Tracks
from ontrack.geometry.frames import wrap_angle

__all__ = ["convert_tracks"]

_OBJECT_TYPE_MAP = {t.value: t for t in ObjectType}


def convert_tracks(
    raw: Mapping[str, Any], path: Path, length: int, options: ScenarioNetOptions
) -> tuple[Tracks, tuple[str, ...], Counter[str]]:
    """Convert ``raw["tracks"]`` (see the module docs) on a ``length``-step grid.

    Returns:
        ``(tracks, raw_types, repairs)``: the tracks in file order, each track's own type
        string, and the repair counts.

    Raises:
        DataFormatError: a missing key, a wrong shape, or (``nan_policy="raise"``) a
            non-finite value at a valid step, naming the field.
    """
    tracks_raw = field_of(raw, "tracks", path, "")
    if not isinstance(tracks_raw, Mapping):
        raise DataFormatError(path, "tracks", "a dict of tracks", type(tracks_raw).__name__)
    ids = tuple(str(k) for k in tracks_raw)
    n = len(ids)
    arrays = TrackArrays.zeros(n, length)
    types: list[str] = []
    raw_types: list[str] = []
    repairs: Counter[str] = Counter()
    for i, (tid, tr) in enumerate(tracks_raw.items()):
        where = f"tracks['{tid}']"
        raw_type = str(field_of(tr, "type", path, where))
        raw_types.append(raw_type)
        types.append(_OBJECT_TYPE_MAP.get(raw_type, ObjectType.OTHER))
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
        sz = np.full((length, 2), np.nan)
        for k, key in enumerate(("length", "width")):
            if key in st:
                sz[:, k] = per_step_array(st[key], path, f"{sw}.{key}", length)
            else:
                repairs["missing_size"] += int(ok.sum())
        for name, arr in (("position", p[:, :2]), ("heading", h), ("velocity", v)):
            bad = ok & ~np.isfinite(arr.reshape(length, -1)).all(axis=1)
            if bad.any():
                if options.nan_policy == "raise":
                    step = int(np.flatnonzero(bad)[0])
                    raise DataFormatError(
                        path, f"{sw}.{name}", "finite values at valid steps", f"NaN at step {step}"
                    )
                repairs[f"nan_{name}"] += int(bad.sum())
                ok = ok & ~bad
        arrays.position[i] = np.where(ok[:, None], p[:, :2], 0.0)
        arrays.heading[i] = np.where(ok, wrap_angle(np.where(ok, h, 0.0)), 0.0)
        arrays.velocity[i] = np.where(ok[:, None], v, 0.0)
        arrays.size[i] = np.where(ok[:, None], sz, 0.0)
        arrays.valid[i] = ok
    return arrays.to_tracks(ids, types), tuple(raw_types), repairs
