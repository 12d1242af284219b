"""Reader for ScenarioNet "scenario description" pickles.

ScenarioNet (the format the UniTraj framework ingests, and what its converters produce for
nuScenes, Waymo, Argoverse 2, ...) stores one scenario per pickle: a plain ``dict`` with numpy
arrays. One module per concept:

- :mod:`~ontrack.data.readers.scenarionet.loading`: safe unpickling (an allow-list of plain
  containers and numpy arrays unless ``trusted=True``) and the field checks of the raw dict.
- :mod:`~ontrack.data.readers.scenarionet.options`: :class:`ScenarioNetOptions` and the
  per-dataset rules behind their defaults (older nuScenes converter, Waymo's road-edge
  orientation, the nuScenes prediction current step).
- :mod:`~ontrack.data.readers.scenarionet.tracks`: the tracks.
- :mod:`~ontrack.data.readers.scenarionet.map_features`: the map (drivable rings, road edges
  oriented road-on-left, centrelines, road lines, crosswalks, model-input-only features).
- :mod:`~ontrack.data.readers.scenarionet.scenario`: one scenario dict or file -> scene.
- :mod:`~ontrack.data.readers.scenarionet.dataset`: dataset directories (index files, listing,
  reading every scenario with skips counted).
"""

from __future__ import annotations

from ontrack.data.readers.scenarionet.dataset import (
    ScenarioNetIndex,
    discover_scenarionet_dirs,
    index_scenarionet_dir,
    is_scenarionet_dir,
    iter_scenarionet_dir,
)
from ontrack.data.readers.scenarionet.loading import load_scenarionet_pickle
from ontrack.data.readers.scenarionet.options import (
    SOURCE_ORIENTED_DATASETS,
    ScenarioNetOptions,
    road_edge_orientation_rule,
)
from ontrack.data.readers.scenarionet.scenario import (
    SOURCE_NAME,
    convert_scenarionet_scenario,
    read_scenarionet_pickle,
    with_drivable_rings,
)

__all__ = [
    "SOURCE_NAME",
    "SOURCE_ORIENTED_DATASETS",
    "ScenarioNetIndex",
    "ScenarioNetOptions",
    "convert_scenarionet_scenario",
    "discover_scenarionet_dirs",
    "index_scenarionet_dir",
    "is_scenarionet_dir",
    "iter_scenarionet_dir",
    "load_scenarionet_pickle",
    "read_scenarionet_pickle",
    "road_edge_orientation_rule",
    "with_drivable_rings",
]
