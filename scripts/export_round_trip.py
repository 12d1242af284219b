"""How far an export's evaluation is from the ``--attack`` evaluation of the same samples.

    python scripts/export_round_trip.py ATTACKED EXPORTED [--metrics min_ade offroad direction]

``ATTACKED`` is ``ontrack evaluate CKPT --data SOURCE --attack V --attack-protocol P`` and
``EXPORTED`` is ``ontrack evaluate CKPT --data EXPORT`` of ``ontrack attack export SOURCE
--variants V --attack-protocol P`` (the same checkpoint and sample settings). Rows are paired by
``(sample_id, attack_kind, attack_power)`` (an export's rows carry their original sample's id);
the original rows of ``ATTACKED`` have no partner and are left out. For each metric it prints
the pairs, the largest and the mean absolute difference, and how many pairs agree to float32
storage precision (``|a - b| <= 1e-5 * max(1, |a|)``); NaN pairs count as equal when both are
NaN. Exit status 1 when a variant row of either side has no partner.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

KEY = ("sample_id", "attack_kind", "attack_power")
#: Relative agreement of float32 storage (about 2**-17 with margin for the re-cut's rounding).
FLOAT32_TOLERANCE = 1e-5


def _rows(directory: Path, metrics: list[str]) -> dict[tuple[str, str, float], np.ndarray]:
    table = pq.read_table(directory / "per_sample.parquet", columns=[*KEY, *metrics])
    columns = table.to_pydict()
    out = {}
    for i, kind in enumerate(columns["attack_kind"]):
        if kind == "none":
            continue
        key = (columns["sample_id"][i], kind, float(columns["attack_power"][i]))
        out[key] = np.array([np.nan if columns[m][i] is None else columns[m][i] for m in metrics])
    return out


def main(argv: list[str] | None = None) -> int:
    """The command (module docs)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("attacked", type=Path, help="evaluation with --attack of the source")
    parser.add_argument("exported", type=Path, help="evaluation of the export directory")
    parser.add_argument("--metrics", nargs="+", default=["min_ade", "offroad", "direction"])
    args = parser.parse_args(argv)
    a, b = _rows(args.attacked, args.metrics), _rows(args.exported, args.metrics)
    shared = sorted(a.keys() & b.keys())
    only = len(a.keys() - b.keys()) + len(b.keys() - a.keys())
    print(f"{len(shared)} attacked rows paired; {only} without a partner")
    if not shared:
        return 1
    x = np.stack([a[k] for k in shared])
    y = np.stack([b[k] for k in shared])
    header = ("metric", "pairs", "max |diff|", "mean |diff|", "float32-equal")
    print(f"{header[0]:<12} {header[1]:>6} {header[2]:>11} {header[3]:>12} {header[4]:>14}")
    for j, name in enumerate(args.metrics):
        both_nan = np.isnan(x[:, j]) & np.isnan(y[:, j])
        diff = np.abs(x[:, j] - y[:, j])
        equal = both_nan | (diff <= FLOAT32_TOLERANCE * np.maximum(1.0, np.abs(x[:, j])))
        finite = diff[~both_nan]
        worst = float(np.nanmax(finite)) if len(finite) else float("nan")
        mean = float(np.nanmean(finite)) if len(finite) else float("nan")
        print(f"{name:<12} {len(shared):>6} {worst:>11.4g} {mean:>12.4g} {int(equal.sum()):>14}")
    return 1 if only else 0


if __name__ == "__main__":
    sys.exit(main())
