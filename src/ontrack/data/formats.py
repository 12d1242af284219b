"""The source formats, in one place (no heavy imports: the command-line parsers read it).

:data:`SourceFormat` is what ``--format`` accepts, what
:func:`~ontrack.data.readers.read_scenes` and the cache (:func:`~ontrack.data.cache.list_units`,
:func:`~ontrack.data.cache.prepare_cache`) take, and :data:`FORMAT_HELP` says what each means.
The readers behind them are registered in :data:`ontrack.data.readers.registry.READERS`.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["ATTACK_MANIFEST_FILE", "FORMAT_HELP", "SOURCE_FORMATS", "SourceFormat"]

SourceFormat = Literal["auto", "scenarionet", "av2", "av2-log", "nuscenes-mini", "synthetic"]

#: Every :data:`SourceFormat`, ``"auto"`` first.
SOURCE_FORMATS: tuple[SourceFormat, ...] = get_args(SourceFormat)

#: One line per format, for help texts.
FORMAT_HELP: dict[SourceFormat, str] = {
    "auto": "detect the format of every file and directory under the path",
    "scenarionet": "a ScenarioNet directory (dataset_summary.pkl) or one scenario pickle",
    "av2": "an Argoverse 2 motion-forecasting scenario directory or scenario_*.parquet",
    "av2-log": "an Argoverse 2 sensor log directory (city_SE3_egovehicle.feather)",
    "nuscenes-mini": "a ScenarioNet directory of whole nuScenes scenes, with a directory of "
    "*_drivable_area.json under it or given by --nuscenes-map-root",
    "synthetic": "generated scenes, 'synthetic:N[:SEED]'",
}

#: The manifest ``ontrack attack export`` writes next to its scene files: the readers know it
#: is no scene (a directory of exported scenes reads without an "unrecognised file").
ATTACK_MANIFEST_FILE = "attack_manifest.parquet"
