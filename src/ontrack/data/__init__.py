"""Data layer: the common scene type, dataset readers, samples and caches.

The names below load on first use, so that ``ontrack data`` builds its parser without numpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ontrack._lazy import lazy_attributes

if TYPE_CHECKING:
    from ontrack.data.scene import OBJECT_TYPES, MapData, Scene, Tracks

__all__ = ["OBJECT_TYPES", "MapData", "Scene", "Tracks"]

__getattr__, __dir__ = lazy_attributes(__name__, dict.fromkeys(__all__, "ontrack.data.scene"))
