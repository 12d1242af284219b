"""Data layer: the common scene type, dataset readers, samples and caches."""

from ontrack.data.scene import OBJECT_TYPES, MapData, Scene, Tracks

__all__ = ["OBJECT_TYPES", "MapData", "Scene", "Tracks"]
