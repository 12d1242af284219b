"""How faithfully the scene attack bends real scenes: the acceptance figures on every real sample.

``python -m ontrack.bench attack-fidelity [--data DIR] [--points 1000] [--out FILE.json]`` reads
every source under ``--data`` (samples with a drivable area; sources without one are counted as
skipped), and for every (type, power) of Table II measures, densified (0.5 m) and vertex-only
(the paper's released code):

- *flips*: of random points within 60 m of each target and 0.2-5 m from the boundary (distance
  from shapely), the fraction whose inside/outside status in the original scene (shapely, on the
  even-odd fill of the scene's rings) differs from that of the warped point in the attacked one;
- *GT on-road*: the fraction of valid ground-truth points on the drivable area, original and
  attacked, and its change in percentage points;
- the largest deviation of attacked centreline yaw from the heading of the warped polyline;
- with the speed correction, how many targets were slowed down and whether every corrected
  history obeys the limit.

Prints a table per source group and overall; ``--out`` writes the figures as JSON (atomically,
never over an existing file).
"""

from __future__ import annotations

import argparse
import functools
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import torch
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from ontrack.attack import TABLE_II_VARIANTS, attack_batch, speed_limit, warp_points
from ontrack.data.samples import AgentSample, collate_samples, extract_samples, to_agent
from ontrack.formats.evaluation.files import variant_label
from ontrack.maps import contains, wrap_angle

BAND = (0.2, 5.0)
RADIUS = 60.0


def _fill(rings: Sequence[np.ndarray]) -> BaseGeometry:
    """Even-odd fill of rings (the drivable-area convention), by shapely."""
    polys = [Polygon(np.asarray(r)[:, :2]).buffer(0) for r in rings]
    return functools.reduce(shapely.symmetric_difference, polys)


def _band_points(area: BaseGeometry, rng: np.random.Generator, count: int) -> np.ndarray:
    out = np.zeros((0, 2))
    for _ in range(20):
        radius = RADIUS * np.sqrt(rng.uniform(size=8 * count))
        angle = rng.uniform(-np.pi, np.pi, size=radius.shape)
        xy = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
        d = shapely.distance(area.boundary, shapely.points(xy))
        out = np.concatenate([out, xy[(d >= BAND[0]) & (d <= BAND[1])]])
        if len(out) >= count:
            break
    return out[:count]


def _measure(
    samples: list[AgentSample], areas: list[BaseGeometry], points: int, seed: int
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    pts = [_band_points(a, rng, points) for a in areas]
    n = max(len(p) for p in pts)
    xy = np.zeros((len(samples), n, 2))
    mask = np.zeros((len(samples), n), dtype=bool)
    truth = np.zeros((len(samples), n), dtype=bool)
    for i, (p, a) in enumerate(zip(pts, areas, strict=True)):
        xy[i, : len(p)] = p
        mask[i, : len(p)] = True
        truth[i, : len(p)] = shapely.contains_xy(a, p[:, 0], p[:, 1])
    batch = collate_samples(samples, dtype=torch.float64)
    q, m, t = torch.as_tensor(xy), torch.as_tensor(mask), torch.as_tensor(truth)
    fv = batch.future_valid
    result: dict[str, Any] = {
        "samples": len(samples),
        "points": int(m.sum()),
        "points_disagreeing_with_shapely_original": int(
            ((contains(q, batch.area, mask=m) != t) & m).sum()
        ),
        "gt_points": int(fv.sum()),
        "gt_on_road": int(contains(batch.future, batch.area, mask=fv).sum()),
        "variants": {},
    }
    dense = attack_batch(batch, TABLE_II_VARIANTS)
    vertex = attack_batch(batch, TABLE_II_VARIANTS, max_edge_length=math.inf)
    corrected = attack_batch(batch, TABLE_II_VARIANTS, speed_correction=True)
    for (kind, power, a), (_, _, v), (_, _, c) in zip(dense, vertex, corrected, strict=True):
        moved = warp_points(q, kind, power)
        start, end, has_next = a.centerlines.segments()
        chord = torch.atan2(end[..., 1] - start[..., 1], end[..., 0] - start[..., 0])
        ok = has_next & ((end - start).norm(dim=-1) > 1e-6)
        yaw_dev = wrap_angle(a.centerlines.yaw - chord).abs()[ok]
        limit = speed_limit(kind, power)
        hv = c.agent_valid[:, 0]
        speed = c.agent_velocity[:, 0].norm(dim=-1)[hv]
        step = (c.agent_position[:, 0, 1:] - c.agent_position[:, 0, :-1]).norm(dim=-1) / 0.1
        step = step[hv[:, 1:] & hv[:, :-1]]
        fastest = max([0.0, *(float(x.max()) for x in (speed, step) if x.numel())])
        result["variants"][variant_label(kind, power)] = {
            "flips": int(((contains(moved, a.area, mask=m) != t) & m).sum()),
            "flips_vertex_only": int(((contains(moved, v.area, mask=m) != t) & m).sum()),
            "gt_on_road": int(contains(a.future, a.area, mask=fv).sum()),
            "gt_on_road_vertex_only": int(contains(v.future, v.area, mask=fv).sum()),
            "max_centerline_yaw_deviation_deg": math.degrees(
                float(yaw_dev.max()) if yaw_dev.numel() else 0.0
            ),
            "speed_corrected": sum(e["attack_speed_scale"] < 1 for e in c.extras),
            "speed_limit": limit,
            "fastest_corrected_target": fastest,
        }
    return result


def _merge(parts: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        k: sum(p[k] for p in parts)
        for k in (
            "samples",
            "points",
            "points_disagreeing_with_shapely_original",
            "gt_points",
            "gt_on_road",
        )
    }
    out["variants"] = {}
    for name in parts[0]["variants"]:
        rows = [p["variants"][name] for p in parts]
        merged: dict[str, Any] = {}
        for k in rows[0]:
            values = [r[k] for r in rows]
            if k.startswith("max_") or k.startswith("fastest"):
                merged[k] = max(values)
            elif k == "speed_limit":
                merged[k] = values[0]
            else:
                merged[k] = sum(values)
        out["variants"][name] = merged
    return out


def _print(title: str, r: dict[str, Any]) -> None:
    base = r["gt_on_road"] / max(r["gt_points"], 1)
    print(
        f"\n{title}: {r['samples']} samples, {r['points']} band points "
        f"({r['points_disagreeing_with_shapely_original']} where ontrack and shapely disagree on "
        f"the original), GT on-road {100 * base:.2f}% of {r['gt_points']}"
    )
    print(
        f"{'variant':16s}{'flips %':>9s}{'vertex %':>10s}{'GT pp':>8s}{'vertex pp':>11s}"
        f"{'yaw dev':>9s}{'slowed':>8s}{'limit':>8s}{'fastest':>9s}"
    )
    sums = Counter[str]()
    for name, v in r["variants"].items():
        gt = 100 * (v["gt_on_road"] / max(r["gt_points"], 1) - base)
        gtv = 100 * (v["gt_on_road_vertex_only"] / max(r["gt_points"], 1) - base)
        print(
            f"{name:16s}{100 * v['flips'] / r['points']:9.3f}"
            f"{100 * v['flips_vertex_only'] / r['points']:10.3f}{gt:+8.2f}{gtv:+11.2f}"
            f"{v['max_centerline_yaw_deviation_deg']:9.3f}{v['speed_corrected']:8d}"
            f"{v['speed_limit']:8.1f}{v['fastest_corrected_target']:9.2f}"
        )
        sums["flips"] += v["flips"]
        sums["vertex"] += v["flips_vertex_only"]
        sums["gt"] += abs(v["gt_on_road"] - r["gt_on_road"])
        sums["gtv"] += abs(v["gt_on_road_vertex_only"] - r["gt_on_road"])
    k = len(r["variants"])
    print(
        f"{'mean':16s}{100 * sums['flips'] / r['points'] / k:9.3f}"
        f"{100 * sums['vertex'] / r['points'] / k:10.3f}"
        f"{100 * sums['gt'] / max(r['gt_points'], 1) / k:8.2f}"
        f"{100 * sums['gtv'] / max(r['gt_points'], 1) / k:11.2f}   (GT columns: mean |change|)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Measure and print the figures."""
    parser = argparse.ArgumentParser(
        prog="python -m ontrack.bench attack-fidelity", description=__doc__
    )
    parser.add_argument("--data", type=Path, default=Path("../shared/data"))
    parser.add_argument("--points", type=int, default=1000, help="band points per sample")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--out", type=Path, default=None, help="JSON file to write (new)")
    args = parser.parse_args(argv)
    from ontrack.data.readers import ReadReport, read_scenes
    from ontrack.io import atomic_write_json

    if args.out is not None and args.out.exists():
        raise SystemExit(
            f"--out {args.out}: exists; choose a new file (results are never replaced)"
        )
    report = ReadReport()
    skipped: Counter[str] = Counter()
    groups: dict[str, list[dict[str, Any]]] = {}
    pending: dict[str, tuple[list[AgentSample], list[BaseGeometry]]] = {}
    fills: dict[int, BaseGeometry] = {}  # the last scene's fill (samples of one map share it)
    seed = 0

    def flush(group: str) -> None:
        nonlocal seed
        samples, areas = pending.pop(group, ([], []))
        if samples:
            groups.setdefault(group, []).append(_measure(samples, areas, args.points, seed))
            seed += 1

    for scene in read_scenes(args.data, report=report):
        samples, why = extract_samples(scene)
        skipped.update({f"{scene.source}: {k}": v for k, v in why.items()})
        if not samples:
            continue
        key = hash(tuple(np.asarray(r).tobytes() for r in scene.map.drivable_rings))
        if key not in fills:
            fills.clear()
            fills[key] = _fill(scene.map.drivable_rings)
        world = fills[key]
        group = scene.source
        for s in samples:
            box = shapely.box(*(s.origin - 150), *(s.origin + 150))
            local = shapely.transform(
                world.intersection(box),
                lambda xy, o=s.origin, y=s.yaw: to_agent(xy, o, np.asarray(y)),
            )
            bucket = pending.setdefault(group, ([], []))
            bucket[0].append(s)
            bucket[1].append(local)
            if len(bucket[0]) >= args.batch_size:
                flush(group)
    for group in list(pending):
        flush(group)
    print(f"skipped candidates: {dict(skipped)}\nread report: {report.summary()}")
    merged = {g: _merge(parts) for g, parts in groups.items()}
    merged["all"] = _merge([p for parts in groups.values() for p in parts])
    for name, r in merged.items():
        _print(name, r)
    if args.out is not None:
        atomic_write_json(args.out, {"skipped": dict(skipped), "groups": merged})
    return 0
