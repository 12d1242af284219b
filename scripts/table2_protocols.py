r"""Table II of the same checkpoints under several attack protocols, side by side.

    python scripts/table2_protocols.py STUDY [STUDY ...] [--baseline SLUG]

Each ``STUDY`` is an ``ontrack study`` directory of one spec with ``attack`` set, all holding the
same runs (trained once, the runs copied into the others and evaluated with ``--attack-protocol``):

    ontrack study docs/experiments/table2_synthetic.yaml --out studies/t2-faithful --jobs 2
    mkdir studies/t2-paper && cp -r studies/t2-faithful/runs studies/t2-paper/
    ontrack study docs/experiments/table2_synthetic.yaml --out studies/t2-paper \
        --attack-protocol paper

Read from every evaluation's ``per_sample.parquet`` (Offroad: a sample's attacked value is its
mean over the variants) and ``summary.json`` (SOR / HOR: the per-scene worst case over powers of
the most probable mode, mean over scenes). Per protocol and row: the mean across training seeds
with its Student-t 95% interval of the attacked Offroad, its change against the original scenes
and against the baseline row (each seed paired with the same seed's baseline), and, for each
protocol after the first, how far it moves "attacked vs baseline" from the first protocol's: the
per-seed difference of the two changes (the same checkpoints), Student-t across seeds. Prints
Markdown.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from ontrack.formats.evaluation.summary import Summary
from ontrack.scoring.stats import seed_interval

_RUN = re.compile(r"^(?P<slug>.+)-s(?P<seed>\d+)$")


def _cell(values: Sequence[float], unit: str = "", digits: int = 3) -> str:
    iv = seed_interval(values)
    sign = "+" if unit == "%" else ""
    spec = f"{sign}.{digits}g"
    return f"{iv.estimate:{spec}}{unit} [{iv.low:{spec}}, {iv.high:{spec}}]"


@functools.cache
def _offroad(evaluation: Path) -> tuple[float, float]:
    """(original, attacked) mean Offroad over the samples of one evaluation.

    Cached: the baseline's is the reference of every other row.
    """
    table = pq.read_table(
        evaluation / "per_sample.parquet", columns=["sample_id", "attack_kind", "offroad"]
    )
    columns = table.to_pydict()
    kinds = np.array(columns["attack_kind"])
    ids = np.array(columns["sample_id"])
    offroad = np.array(columns["offroad"], dtype=np.float64)
    original = offroad[kinds == "none"]
    attacked_ids, inverse = np.unique(ids[kinds != "none"], return_inverse=True)
    sums = np.bincount(inverse, weights=offroad[kinds != "none"], minlength=len(attacked_ids))
    per_sample = sums / np.bincount(inverse, minlength=len(attacked_ids))
    return float(np.nanmean(original)), float(np.nanmean(per_sample))


def _worst_case(evaluation: Path) -> dict[str, float]:
    """SOR / HOR in %: original, worst case over powers (all kinds)."""
    summary = Summary.read(evaluation / "summary.json")
    if summary.attack is None:
        raise SystemExit(f"{evaluation}: an evaluation without --attack")
    out = {}
    for key, worst in (("sor", summary.attack.sor), ("hor", summary.attack.hor)):
        out[f"{key}_original"] = 100 * summary.metrics[worst.metric].estimate
        out[f"{key}_worst"] = 100 * worst.all.estimate
    return out


def _study(root: Path) -> tuple[str, dict[str, dict[int, Path]]]:
    record = json.loads((root / "study.json").read_text())
    runs: dict[str, dict[int, Path]] = {}
    for evaluation in sorted((root / "evaluations").iterdir()):
        if (match := _RUN.match(evaluation.name)) and (evaluation / "summary.json").is_file():
            runs.setdefault(match["slug"], {})[int(match["seed"])] = evaluation
    return record.get("attack_protocol", "faithful"), runs


def main(argv: list[str] | None = None) -> int:
    """The command (module docs)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("studies", type=Path, nargs="+")
    parser.add_argument("--baseline", help="the baseline row's slug (default: the first run)")
    args = parser.parse_args(argv)
    studies = [_study(root) for root in args.studies]
    # the rows in the spec's order (study.json lists every run, seed by seed)
    recorded = json.loads((args.studies[0] / "study.json").read_text())["runs"]
    slugs = list(dict.fromkeys(r["slug"].rsplit("-s", 1)[0] for r in recorded))
    baseline = args.baseline or slugs[0]
    seeds = sorted(studies[0][1][baseline])
    changes: dict[tuple[str, str], list[float]] = {}
    print(
        "| row | protocol | seeds | Offroad original | attacked | attacked vs original | "
        "attacked vs baseline | shift from " + studies[0][0] + " |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for slug in slugs:
        for protocol, runs in studies:
            pairs = [_offroad(runs[slug][k]) for k in seeds]
            base = [_offroad(runs[baseline][k])[1] for k in seeds]
            rise = [100 * (a - o) / o for o, a in pairs]
            cells = [
                slug,
                protocol,
                str(len(seeds)),
                _cell([o for o, _ in pairs]),
                _cell([a for _, a in pairs]),
                _cell(rise, "%", 3),
            ]
            if slug == baseline:
                cells += ["-", "-"]
            else:
                change = [100 * (a - b) / b for (_, a), b in zip(pairs, base, strict=True)]
                changes[(slug, protocol)] = change
                first = changes[(slug, studies[0][0])]
                shift = [c - f for c, f in zip(change, first, strict=True)]
                cells += [
                    _cell(change, "%"),
                    "-" if protocol == studies[0][0] else _cell(shift, "%"),
                ]
            print("| " + " | ".join(cells) + " |")
    print()
    print("| row | protocol | SOR original | SOR worst case | HOR original | HOR worst case |")
    print("|---|---|---:|---:|---:|---:|")
    for slug in slugs:
        for protocol, runs in studies:
            values = [_worst_case(runs[slug][k]) for k in seeds]
            keys = ("sor_original", "sor_worst", "hor_original", "hor_worst")
            print(
                "| "
                + " | ".join([slug, protocol, *(_cell([v[key] for v in values]) for key in keys)])
                + " |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
