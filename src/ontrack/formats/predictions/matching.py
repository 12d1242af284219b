"""Matching a prediction file's entries to the samples of a source.

A sample may be addressed by its ``sample_id``, by ``(scenario_id, track_id)`` or, for a sample
made from a nuScenes prediction sample, by ``(instance, sample)``
(:func:`~ontrack.formats.predictions.nuscenes.nuscenes_key`). Every entry without a sample and
every sample without an entry is counted by reason (or raised with ``strict``). When matched, a
trajectory farther than :data:`~ontrack._limits.COORDINATE_RANGE` from its sample's origin in
``x`` or ``y`` is ``coordinate out of range`` (left out: no geometry is exact there).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np
from numpy.typing import NDArray

from ontrack._limits import COORDINATE_RANGE
from ontrack.formats.evaluation.files import SAMPLE_ID_COLUMN
from ontrack.formats.predictions.entries import PredictionEntry, PredictionFile
from ontrack.formats.predictions.nuscenes import nuscenes_key
from ontrack.formats.predictions.problems import ProblemLog

__all__ = ["match_predictions", "sample_keys"]

#: Key kind -> the reason an entry of that kind without a sample is counted under.
_NOT_IN_DATA = {
    "sample_id": "sample_id not in the data",
    "scenario_track": "scenario_id/track_id not in the data",
    "instance_sample": "instance/sample not in the data",
}


def sample_keys(scenario_id: str, track_id: str, sample_id: str) -> list[tuple[str, Hashable]]:
    """The keys under which a prediction file may address one sample."""
    keys: list[tuple[str, Hashable]] = [
        ("sample_id", sample_id),
        ("scenario_track", (scenario_id, track_id)),
    ]
    instance_sample = nuscenes_key(scenario_id, track_id)
    if instance_sample is not None:
        keys.append(("instance_sample", instance_sample))
    return keys


def _out_of_range(entry: PredictionEntry, origin: NDArray[np.float64]) -> float:
    """The largest ``|coordinate - origin|`` of an entry (metres, per axis)."""
    return float(np.abs(entry.trajectories - origin).max())


def _sample_of(
    predictions: PredictionFile,
    entry: PredictionEntry,
    hits: list[int],
    matched: dict[int, PredictionEntry],
    samples: Sequence[tuple[str, str, str]],
    problems: ProblemLog,
) -> int | None:
    """The one sample ``entry`` is for (its key's ``hits``), else None (counted).

    None when no sample has the key, several do, or the one that does already has predictions.
    """
    prefix = f"{predictions.path}: {entry.where} (key {entry.label})"
    if not hits:
        problems.report(
            "predictions_without_sample",
            _NOT_IN_DATA[entry.key[0]],
            f"{prefix}: no sample of the data has this key",
        )
        return None
    if len(hits) > 1:
        problems.report(
            "predictions_without_sample",
            "ambiguous key",
            f"{prefix}: {len(hits)} samples (windows of a log) have this key; add a "
            f"{SAMPLE_ID_COLUMN!r} column: it is needed to tell them apart (`ontrack data "
            "export` writes it)",
        )
        return None
    if hits[0] in matched:
        problems.report(
            "malformed",
            "duplicate key",
            f"{prefix}: sample {samples[hits[0]][2]!r} already has predictions from "
            f"{matched[hits[0]].where}",
        )
        return None
    return hits[0]


def match_predictions(
    predictions: PredictionFile,
    samples: Sequence[tuple[str, str, str]],
    problems: ProblemLog,
    origins: NDArray[np.float64] | None = None,
) -> dict[int, PredictionEntry]:
    """Match entries to samples; count every entry and sample left without a partner.

    Args:
        predictions: the file's entries.
        samples: ``(scenario_id, track_id, sample_id)`` of each sample.
        problems: where unmatched entries and samples are counted (or raised).
        origins: optional ``(N, 2)`` world positions of the samples' agent frames: an entry
            with a coordinate farther than :data:`~ontrack._limits.COORDINATE_RANGE` from
            its sample's origin is ``coordinate out of range`` (malformed, left out).

    Returns:
        Sample index -> its entry.
    """
    index: dict[tuple[str, Hashable], list[int]] = {}
    for i, (scen, track, sid) in enumerate(samples):
        for key in sample_keys(scen, track, sid):
            index.setdefault(key, []).append(i)
    matched: dict[int, PredictionEntry] = {}
    path = predictions.path
    for entry in predictions.entries:
        hit = _sample_of(predictions, entry, index.get(entry.key, []), matched, samples, problems)
        if hit is None:
            continue
        if origins is not None:
            reach = _out_of_range(entry, origins[hit])
            if reach > COORDINATE_RANGE:
                problems.report(
                    "malformed",
                    "coordinate out of range",
                    f"{path}: {entry.where} (key {entry.label}): {predictions.trajectory_field}: "
                    f"a coordinate {reach:.3g} m from the sample's origin; at most "
                    f"{COORDINATE_RANGE:g} m is scored",
                )
                continue
        matched[hit] = entry
    for i, (_, _, sid) in enumerate(samples):
        if i not in matched:
            problems.report(
                "samples_without_prediction",
                "no prediction in the file",
                f"{path}: sample {sid!r}: no prediction",
            )
    return matched
