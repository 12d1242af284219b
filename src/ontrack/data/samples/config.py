"""Settings of sample extraction and the vocabularies samples are labelled with.

:class:`SampleConfig` (every field enters the cache key), :class:`MapKind` (what a sample's
``area_edges`` holds; defined with the scene types in :mod:`ontrack.data.scene`) and
:class:`SkipReason` (why a candidate did not become a sample).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import StrEnum
from typing import Any, Literal

from ontrack.data.scene import MAP_KINDS, MapKind

__all__ = ["MAP_KINDS", "SKIP_REASONS", "MapKind", "SampleConfig", "SkipReason"]


class SkipReason(StrEnum):
    """Why :func:`~ontrack.data.samples.extract_samples` did not turn a candidate into a sample.

    Counted per reason in the samples' skip counts (and so in the sources' counts, the cache
    manifest and ``data inspect``); a member is its string value, which is what those hold.
    """

    #: A dataset target not valid at the current step (or a current step outside the scene).
    TARGET_NOT_VALID = "target not valid at current step"
    #: The scene ends before ``future_steps`` steps after the current one.
    FUTURE_TOO_SHORT = "future shorter than horizon"
    #: A dataset target with fewer than ``min_valid_future_steps`` valid future steps.
    NO_VALID_FUTURE = "no valid future"
    #: With ``require_drivable_area``: the scene has no map boundary (drivable rings or road
    #: edges), or none within ``map_radius`` of the target.
    NO_DRIVABLE_AREA = "no drivable area"
    #: A ``"moving_vehicles"`` candidate with an unobserved future (or history) step.
    NOT_FULLY_OBSERVED = "not fully observed"
    #: A ``"moving_vehicles"`` candidate that moves at most ``min_future_displacement``.
    TOO_LITTLE_MOTION = "moves less than min_future_displacement"
    #: A whole log shorter than one history plus future window.
    SCENE_TOO_SHORT = "scene shorter than one window"
    #: A ``"moving_vehicles"`` future farther than ``max_future_centerline_distance`` from
    #: every centreline.
    LEAVES_MAP_COVERAGE = "future leaves map coverage"
    #: ``target_selection="dataset"`` on a scene without a current step or targets.
    NO_DATASET_TARGETS = "no dataset targets"


#: The :class:`SkipReason` values.
SKIP_REASONS: tuple[str, ...] = tuple(r.value for r in SkipReason)


@dataclass(frozen=True)
class SampleConfig:
    """How samples are cut from scenes. Every field enters the cache key.

    Attributes:
        history_steps: steps up to and including the current one (21 = 2 s at 10 Hz).
        future_steps: steps after the current one (60 = 6 s at 10 Hz).
        sample_rate_hz: the time grid of samples; scenes at another rate are resampled.
        window_stride: steps between the current steps of consecutive windows of whole logs
            (10 = 1 s at 10 Hz).
        num_agents: agents per sample ``N``, the target included (index 0); the ``N - 1`` others
            are the nearest by distance at the current step among those valid then.
        polyline_spacing: resampling step of map polylines, metres.
        polyline_window_ahead: the polyline window is centred this far ahead of the target, m.
        polyline_window_half_size: half the side of the square polyline window, metres.
        polyline_points: points per polyline piece ``S``.
        max_polylines: pieces kept per sample ``L`` (the nearest to the target).
        edges_from_drivable_area: use the drivable-area rings as ``ROAD_EDGE`` polylines when the
            source has no road edges.
        map_radius: crop radius of the drivable area and centrelines around the target, metres
            (200 m covers 6 s at 33 m/s).
        target_selection: ``"auto"``, ``"dataset"`` or ``"moving_vehicles"`` (module docs).
        min_future_displacement: ``"moving_vehicles"`` keeps tracks whose largest distance from
            the current position over the future exceeds this, metres.
        require_full_history: ``"moving_vehicles"`` also requires every history step valid
            (steps before the scene start count as not observed).
        require_drivable_area: skip samples whose cropped map boundary (drivable area or road
            edges) has no edge (reason ``"no drivable area"``); when False they are kept with
            an empty one.
        min_valid_future_steps: ``"dataset"`` targets need at least this many valid future
            steps (reason ``"no valid future"``).
        max_future_centerline_distance: when set, ``"moving_vehicles"`` targets whose future
            comes farther than this (metres) from every centreline point are skipped with reason
            ``"future leaves map coverage"``: vehicles driving into unmapped parking lots and
            driveways, or off the edge of a log's map crop (Argoverse 2 sensor-log maps cover
            only the surroundings of the recording vehicle's route). None keeps them all.
    """

    history_steps: int = 21
    future_steps: int = 60
    sample_rate_hz: float = 10.0
    window_stride: int = 10
    num_agents: int = 16
    polyline_spacing: float = 0.5
    polyline_window_ahead: float = 30.0
    polyline_window_half_size: float = 50.0
    polyline_points: int = 20
    max_polylines: int = 256
    edges_from_drivable_area: bool = True
    map_radius: float = 200.0
    target_selection: Literal["auto", "dataset", "moving_vehicles"] = "auto"
    min_future_displacement: float = 2.0
    require_full_history: bool = True
    require_drivable_area: bool = True
    min_valid_future_steps: int = 1
    max_future_centerline_distance: float | None = None

    def __post_init__(self) -> None:
        positive_int = ("history_steps", "future_steps", "window_stride", "num_agents")
        for name in (*positive_int, "polyline_points", "max_polylines", "min_valid_future_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"SampleConfig.{name}: expected an integer >= 1, got {value!r}")
        for name in (
            "sample_rate_hz",
            "polyline_spacing",
            "polyline_window_half_size",
            "map_radius",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0 and math.isfinite(value)):
                raise ValueError(f"SampleConfig.{name}: expected a positive number, got {value!r}")
        if self.target_selection not in ("auto", "dataset", "moving_vehicles"):
            raise ValueError(
                "SampleConfig.target_selection: expected 'auto', 'dataset' or "
                f"'moving_vehicles', got {self.target_selection!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the fields (for cache keys and manifests)."""
        return asdict(self)
