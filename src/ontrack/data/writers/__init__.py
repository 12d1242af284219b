"""Scene writers: a :class:`~ontrack.data.scene.Scene` in the exchange formats others read.

The mirror of :mod:`ontrack.data.readers`: what a writer writes, the reader of its format reads
back into the same scene (up to what the format cannot hold, named in each module).

- :mod:`~ontrack.data.writers.scenarionet`: ScenarioNet scenario pickles (every source).
- :mod:`~ontrack.data.writers.argoverse2`: the Argoverse 2 motion-forecasting layout
  (``<id>/scenario_<id>.parquet`` + ``log_map_archive_<id>.json``).
"""

from ontrack.data.writers.scenarionet import (
    scenario_dict,
    write_scenarionet_index,
    write_scenarionet_pickle,
)

__all__ = ["scenario_dict", "write_scenarionet_index", "write_scenarionet_pickle"]
