"""A model from outside ontrack: constant-velocity predictions for scene files, as a submission.

    python scripts/constant_velocity_predictions.py SCENES_DIR --out predictions.parquet
        [--future-steps 60] [--dt 0.1]

Reads every scene file under ``SCENES_DIR`` with plain ``pickle`` (ScenarioNet ``sd_*.pkl``) and
``pyarrow`` (Argoverse 2 ``scenario_*.parquet``), never with ontrack, so it stands for any model
that reads the files itself: an original source, or a directory written by ``ontrack attack
export``. For every target (``metadata.tracks_to_predict``; the Argoverse 2 focal track) it
extrapolates the recorded velocity at the current step (``metadata.current_time_index``, else
the last step before the ``--future-steps`` future; the last ``observed`` step for Argoverse 2)
over ``--future-steps`` steps of ``--dt`` seconds, one mode of probability 1, in world
coordinates, and writes an Argoverse 2 submission Parquet (``scenario_id``, ``track_id``,
``probability``, ``predicted_trajectory_x`` / ``_y``). The scenes of an export name their
sample's id (``tracks_to_predict[id]["sample_id"]``; the Argoverse 2 schema metadata
``ontrack.sample_ids``): the file then has a ``sample_id`` column, the export id that ``ontrack
evaluate --predictions FILE --data EXPORT_DIR`` matches. Original scenes are keyed by
``(scenario_id, track_id)``, the submission's own key. Needs only numpy and pyarrow.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

#: One target: scenario id, track id, sample id (None: not named by the file), world position
#: (2,) and velocity (2,) at the current step.
Target = tuple[str, str, "str | None", np.ndarray, np.ndarray]

_INDEX_FILES = {"dataset_summary.pkl", "dataset_mapping.pkl"}


def scenarionet_targets(path: Path, future_steps: int) -> Iterator[Target]:
    """The targets of one ScenarioNet pickle."""
    with path.open("rb") as f:
        raw = pickle.load(f)
    meta = raw["metadata"]
    length = int(raw["length"])
    current = meta.get("current_time_index")
    current = length - 1 - future_steps if current is None else int(current)
    scenario = str(meta.get("scenario_id", raw.get("id")))
    for track_id, entry in meta["tracks_to_predict"].items():
        state = raw["tracks"][track_id]["state"]
        if not bool(np.asarray(state["valid"])[current]):
            continue
        position = np.asarray(state["position"], dtype=np.float64)[current, :2]
        velocity = np.asarray(state["velocity"], dtype=np.float64)[current, :2]
        sample_id = entry.get("sample_id")
        yield scenario, str(track_id), sample_id, position, velocity


def av2_targets(path: Path) -> Iterator[Target]:
    """The focal track of one Argoverse 2 scenario Parquet."""
    table = pq.read_table(path)
    names = json.loads((table.schema.metadata or {}).get(b"ontrack", b"{}")).get("sample_ids", {})
    rows = table.to_pydict()
    focal = str(rows["focal_track_id"][0])
    steps = [
        i
        for i, (track, observed) in enumerate(zip(rows["track_id"], rows["observed"], strict=True))
        if str(track) == focal and observed
    ]
    now = max(steps, key=lambda i: rows["timestep"][i])
    position = np.array([rows["position_x"][now], rows["position_y"][now]], dtype=np.float64)
    velocity = np.array([rows["velocity_x"][now], rows["velocity_y"][now]], dtype=np.float64)
    yield str(rows["scenario_id"][0]), focal, names.get(focal), position, velocity


def scene_targets(root: Path, future_steps: int) -> Iterator[Target]:
    """The targets of every scene file under ``root``, file by file in name order."""
    for path in sorted(root.rglob("*")):
        if path.suffix == ".pkl" and path.name not in _INDEX_FILES:
            yield from scenarionet_targets(path, future_steps)
        elif path.name.startswith("scenario_") and path.suffix == ".parquet":
            yield from av2_targets(path)


def constant_velocity_submission(root: Path, future_steps: int, dt: float) -> pa.Table:
    """The submission table of every target under ``root`` (module docs)."""
    columns: dict[str, list[object]] = {
        "scenario_id": [],
        "track_id": [],
        "probability": [],
        "predicted_trajectory_x": [],
        "predicted_trajectory_y": [],
        "sample_id": [],
    }
    ahead = dt * np.arange(1, future_steps + 1, dtype=np.float64)[:, None]
    for scenario, track, sample_id, position, velocity in scene_targets(root, future_steps):
        path = position + ahead * velocity
        columns["scenario_id"].append(scenario)
        columns["track_id"].append(track)
        columns["probability"].append(1.0)
        columns["predicted_trajectory_x"].append(path[:, 0].tolist())
        columns["predicted_trajectory_y"].append(path[:, 1].tolist())
        columns["sample_id"].append(sample_id)
    if not columns["scenario_id"]:
        raise SystemExit(f"{root}: no scene file with a target")
    if any(s is None for s in columns["sample_id"]):
        del columns["sample_id"]  # original scenes: keyed by (scenario_id, track_id)
    return pa.table(columns)


def main(argv: list[str] | None = None) -> int:
    """Write the submission; refuses to overwrite a file."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", type=Path, help="a directory of scene files")
    parser.add_argument("--out", type=Path, required=True, help="the new submission .parquet")
    parser.add_argument("--future-steps", type=int, default=60, help="points per trajectory")
    parser.add_argument("--dt", type=float, default=0.1, help="seconds between points")
    args = parser.parse_args(argv)
    if args.out.exists():
        raise SystemExit(f"{args.out}: exists (never overwritten)")
    table = constant_velocity_submission(args.scenes, args.future_steps, args.dt)
    partial = args.out.with_name(args.out.name + ".partial")
    pq.write_table(table, partial)
    partial.rename(args.out)
    print(f"{table.num_rows} predictions written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
