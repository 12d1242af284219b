"""ScenarioNet conversion options and the per-dataset rules that fill their ``None`` defaults.

ScenarioNet files from different converters need different handling, decided per file from
``metadata.dataset`` and the file's own signature:

- nuScenes, older converter (:func:`is_legacy_nuscenes`): its ``boundary_*`` rings do not follow
  the drivable-area layer and its lane connectors are labelled ``LANE_SURFACE_STREET``.
- road-edge orientation (:func:`road_edge_orientation_rule`): Waymo stores its road edges with
  the road on their left and keeps them; every other source is oriented by the nearest lanes.
- current step (:func:`current_index_rule`): nuScenes prediction samples end 6 s after it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from ontrack.data.scene import FloatArray

__all__ = [
    "SOURCE_ORIENTED_DATASETS",
    "ScenarioNetOptions",
    "current_index_rule",
    "is_legacy_nuscenes",
    "road_edge_orientation_rule",
]

#: ``metadata.dataset`` values whose ``ROAD_EDGE_*`` polylines are stored road-on-left and are
#: kept as they are (see the module docs for the measurement behind it).
SOURCE_ORIENTED_DATASETS = frozenset({"waymo"})


@dataclass(frozen=True)
class ScenarioNetOptions:
    """How to convert ScenarioNet scenarios.

    Attributes:
        use_boundary_rings: use the ``boundary_*`` features as the drivable area. ``None``
            (default) decides per file: yes, unless the file comes from the older nuScenes
            converter (signature: ``metadata.dataset == "nuscenes"`` and lane features of type
            ``LANE_SURFACE_STREET`` that carry ``speed_limit_kmh`` but no ``polygon``), whose rings
            were built from road segments and blocks and do not follow the drivable-area layer.
        drivable_rings: rings supplied by the caller (same frame as the scenario); when given
            they replace any ``boundary_*`` rings.
        legacy_connectors: mark ``LANE_SURFACE_STREET`` features with ``speed_limit_kmh`` and no
            ``polygon`` as intersection connectors. ``None`` (default) enables it exactly when the
            older-nuScenes-converter signature is seen: that converter labelled nuScenes lane
            connectors as ``LANE_SURFACE_STREET`` and gave only them a speed limit (checked on
            the sample data by matching map tokens against the newer converter's
            ``LANE_SURFACE_UNSTRUCTURE`` features).
        future_steps: number of future steps after the current one, used to set
            ``current_index = length - 1 - future_steps`` when the file has no
            ``metadata.current_time_index``. ``None``: 60 for nuScenes files that have
            ``tracks_to_predict`` (the prediction challenge's 6 s at 10 Hz), otherwise no current
            index.
        nan_policy: what to do with a non-finite position, heading or velocity at a step marked
            valid: ``"invalidate"`` marks the step invalid and counts it in
            ``scene.attributes["repairs"]``; ``"raise"`` raises :class:`DataFormatError`.
        orient_road_edges: how ``ROAD_EDGE_*`` polylines get the road on their left:
            ``None`` (default) decides per file with :func:`road_edge_orientation_rule`;
            ``True`` always applies the nearest-lane vote; ``False`` keeps the stored
            orientation.
        road_edge_search_radius: metres within which a centreline point must lie to orient an
            edge.
        trusted: unpickle without the allow-list.
        source: ``Scene.source`` to set; ``None`` uses ``metadata.dataset``.
    """

    use_boundary_rings: bool | None = None
    drivable_rings: tuple[FloatArray, ...] | None = None
    legacy_connectors: bool | None = None
    future_steps: int | None = None
    nan_policy: Literal["invalidate", "raise"] = "invalidate"
    orient_road_edges: bool | None = None
    road_edge_search_radius: float = 30.0
    trusted: bool = False
    source: str | None = None


def is_legacy_nuscenes(raw: Mapping[str, Any]) -> bool:
    """Whether a scenario dict comes from the older nuScenes converter.

    Signature: ``metadata.dataset == "nuscenes"`` and ``LANE_SURFACE_STREET`` lane features that
    carry ``speed_limit_kmh`` but no ``polygon`` (see :class:`ScenarioNetOptions`).
    """
    meta = raw.get("metadata", {})
    if not isinstance(meta, Mapping) or meta.get("dataset") != "nuscenes":
        return False
    feats = raw.get("map_features", {})
    if not isinstance(feats, Mapping):
        return False
    return any(
        isinstance(f, Mapping)
        and f.get("type") == "LANE_SURFACE_STREET"
        and "speed_limit_kmh" in f
        and "polygon" not in f
        for f in feats.values()
    )


def road_edge_orientation_rule(dataset: str, option: bool | None = None) -> str:
    """The one place that decides how a source's road edges get the road on their left.

    Args:
        dataset: ``metadata.dataset`` of the file.
        option: :attr:`ScenarioNetOptions.orient_road_edges`.

    Returns:
        ``"source"`` (keep the stored orientation: ``option`` is False, or ``option`` is None
        and ``dataset`` is in :data:`SOURCE_ORIENTED_DATASETS`) or ``"nearest lane"``
        (:func:`~ontrack.data.readers._road_edges.orient_road_edges`).
    """
    if option is None:
        return "source" if dataset.lower() in SOURCE_ORIENTED_DATASETS else "nearest lane"
    return "nearest lane" if option else "source"


def current_index_rule(
    meta: Mapping[str, Any], length: int, future_steps: int | None, dataset: str, has_targets: bool
) -> tuple[int | None, str]:
    """The current step of a scenario and the rule that gave it.

    Args:
        meta: the scenario's ``metadata``.
        length: number of steps.
        future_steps: :attr:`ScenarioNetOptions.future_steps`.
        dataset: ``metadata.dataset``.
        has_targets: whether the scenario has ``tracks_to_predict``.

    Returns:
        ``(current, rule)``: ``metadata.current_time_index`` when present, else
        ``length - 1 - future_steps`` when ``future_steps`` is given, else ``length - 61`` for
        nuScenes files with targets (the prediction challenge's 6 s at 10 Hz), else None; and
        the rule in words (kept in ``scene.attributes["current_index_rule"]``). The index is
        not range-checked here.
    """
    current: int | None
    if meta.get("current_time_index") is not None:
        current = int(meta["current_time_index"])
        rule = "metadata.current_time_index"
    elif future_steps is not None:
        current = length - 1 - future_steps
        rule = f"length - 1 - {future_steps} (option)"
    elif dataset == "nuscenes" and has_targets:
        current = length - 61
        rule = "length - 61 (nuScenes prediction: 6 s future at 10 Hz)"
    else:
        current = None
        rule = "none"
    return current, rule
