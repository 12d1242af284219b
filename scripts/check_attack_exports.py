"""Check every scene file of ``ontrack attack export`` directories with readers from elsewhere.

    python scripts/check_attack_exports.py EXPORT_DIR [EXPORT_DIR ...] [--metadrive-python PY]

Argoverse 2 scenes (``av2/<id>/``) are loaded with av2's ``load_argoverse_scenario_parquet`` and
``ArgoverseStaticMap.from_json``; ScenarioNet pickles (``scenarionet/sd_*.pkl``) are given to
MetaDrive's ``ScenarioDescription.sanity_check`` in the Python named by ``--metadrive-python``
(MetaDrive lives in its own environment: ``python -m venv md && md/bin/pip install
metadrive-simulator==0.4.3``). Prints the counts per directory and exits 1 on the first failure,
naming the file.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

_SANITY = """
import pickle, sys
from metadrive.scenario.scenario_description import ScenarioDescription
for path in sys.stdin.read().split():
    with open(path, "rb") as f:
        try:
            ScenarioDescription.sanity_check(pickle.load(f), check_self_type=True, valid_check=True)
        except Exception as error:
            sys.exit(f"{path}: {error!r}")
"""


def check_av2(directory: Path) -> int:
    """Load every Argoverse 2 scene of an export with av2's own readers; the number checked."""
    from av2.datasets.motion_forecasting.scenario_serialization import (
        load_argoverse_scenario_parquet,
    )
    from av2.map.map_api import ArgoverseStaticMap

    count = 0
    for scene_dir in sorted(p for p in (directory / "av2").glob("*") if p.is_dir()):
        (parquet,) = scene_dir.glob("scenario_*.parquet")
        (map_json,) = scene_dir.glob("log_map_archive_*.json")
        try:
            scenario = load_argoverse_scenario_parquet(parquet)
            static = ArgoverseStaticMap.from_json(map_json)
        except Exception as error:
            sys.exit(f"{scene_dir}: {error!r}")
        if not scenario.tracks or not static.vector_lane_segments:
            sys.exit(f"{scene_dir}: no tracks or no lane segments")
        count += 1
    return count


def check_scenarionet(directory: Path, python: str | None) -> int:
    """Run MetaDrive's sanity check on every ScenarioNet pickle of an export; the number checked."""
    files = sorted((directory / "scenarionet").glob("sd_*.pkl"))
    if not files or python is None:
        return 0
    done = subprocess.run(
        [python, "-c", _SANITY], input="\n".join(map(str, files)), text=True, check=False
    )
    if done.returncode != 0:
        sys.exit(1)
    return len(files)


def main() -> None:
    """Check the directories given on the command line; see the module docs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("exports", nargs="+", type=Path)
    parser.add_argument("--metadrive-python", help="a Python with metadrive-simulator installed")
    args = parser.parse_args()
    for directory in args.exports:
        av2_count = check_av2(directory)
        sn_count = check_scenarionet(directory, args.metadrive_python)
        sn_note = "" if args.metadrive_python else " (no --metadrive-python: not checked)"
        print(
            f"{directory}: {av2_count} Argoverse 2 scenes loaded by av2, "
            f"{sn_count} ScenarioNet pickles passed MetaDrive's sanity check{sn_note}"
        )


if __name__ == "__main__":
    main()
