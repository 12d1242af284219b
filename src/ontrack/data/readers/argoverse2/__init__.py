"""Readers for Argoverse 2: motion-forecasting scenarios and annotated sensor logs.

One module per file kind:

- :mod:`~ontrack.data.readers.argoverse2.scenario`: motion-forecasting scenarios
  (``scenario_<id>.parquet`` with its map; 110 steps at 10 Hz, focal and scored targets,
  nominal sizes).
- :mod:`~ontrack.data.readers.argoverse2.log`: annotated sensor logs (ego-frame cuboids moved
  to the city frame with the ego poses, 10 Hz sweep grid, finite-difference velocities).
- :mod:`~ontrack.data.readers.argoverse2.maps`: ``log_map_archive_*.json`` maps of both kinds
  (unioned drivable areas, centrelines from the JSON or from the lane boundaries, road lines,
  crossings).

Each reads through the ``av2`` package or with pyarrow/JSON alone (``backend``); both give the
same scene.
"""

from __future__ import annotations

from ontrack.data.readers.argoverse2.log import (
    AV2_LOG_SOURCE,
    EGO_SIZE,
    find_log_files,
    is_av2_log_dir,
    quat_to_rotation,
    read_av2_log,
)
from ontrack.data.readers.argoverse2.maps import Av2MapOptions, read_av2_map
from ontrack.data.readers.argoverse2.scenario import (
    AV2_SCENARIO_SOURCE,
    NOMINAL_SIZE,
    find_scenario_files,
    is_av2_scenario_dir,
    read_av2_scenario,
)

__all__ = [
    "AV2_LOG_SOURCE",
    "AV2_SCENARIO_SOURCE",
    "EGO_SIZE",
    "NOMINAL_SIZE",
    "Av2MapOptions",
    "find_log_files",
    "find_scenario_files",
    "is_av2_log_dir",
    "is_av2_scenario_dir",
    "quat_to_rotation",
    "read_av2_log",
    "read_av2_map",
    "read_av2_scenario",
]
