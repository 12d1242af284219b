"""``ontrack data inspect SOURCE [--json] [--plot OUT.png] [--strict]``.

Reads a raw source (or a prepared cache directory, recognised by its ``manifest.json``),
extracts the samples and reports the windows, the skipped candidates by reason, and the fraction
of the targets' valid ground-truth future points that lie inside the sample's own (agent-frame,
cropped) drivable area or on the road side of its road edges, measured with
:func:`ontrack.contains`; overall, by target type (pedestrians walk off the road) and per source.
It also counts the samples per map kind (``extras["map_kind"]``) and those with a short history
(padded and masked, not skipped).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ontrack.cli.sample_arguments import (
    add_sample_arguments,
    config_from_args,
    explain_no_samples,
    print_skipped_files,
    reader_options,
)

if TYPE_CHECKING:
    # The parser is built without torch; the handler imports what it needs.
    from ontrack.data.cache import ReaderOptions
    from ontrack.data.samples import AgentSample, SampleConfig

__all__ = ["add_inspect_command", "future_on_drivable", "inspect_source"]


def future_on_drivable(samples: Sequence[AgentSample], chunk: int = 64) -> tuple[int, int]:
    """(inside, total) valid future points of the targets, against each sample's own area.

    Points are tested with :func:`ontrack.contains` (strictly inside) in float64, in the
    agent frame, on the cropped drivable area stored with the sample.
    """
    import torch

    from ontrack.data.samples import collate_samples
    from ontrack.maps.queries import contains

    inside = total = 0
    for start in range(0, len(samples), chunk):
        batch = collate_samples(samples[start : start + chunk], dtype=torch.float64)
        hit = contains(batch.future, batch.area, mask=batch.future_valid)
        inside += int(hit.sum())
        total += int(batch.future_valid.sum())
    return inside, total


def _map_compliance(samples: Sequence[AgentSample], cfg: SampleConfig) -> dict[str, Any]:
    """Future-on-road fractions by target type, map kinds and short histories of samples."""
    from ontrack.data.scene import OBJECT_TYPES

    by_type: dict[str, Any] = {}
    for name in OBJECT_TYPES:
        group = [s for s in samples if OBJECT_TYPES[int(s.agent_type[0])] == name]
        if group:
            inside, total = future_on_drivable(group)
            by_type[name] = {
                "windows": len(group),
                "future_points": total,
                "future_on_drivable_fraction": inside / total if total else None,
            }
    kinds = Counter(str(s.extras.get("map_kind", "drivable_area")) for s in samples)
    short = sum(
        int(s.extras.get("history_steps_available", cfg.history_steps)) < cfg.history_steps
        for s in samples
    )
    return {
        "future_on_drivable_by_type": by_type,
        "map_kinds": dict(sorted(kinds.items())),
        "short_history": short,
    }


def _group(samples: Iterable[AgentSample]) -> dict[str, list[AgentSample]]:
    groups: dict[str, list[AgentSample]] = {}
    for s in samples:
        groups.setdefault(str(s.extras.get("source_name", s.extras.get("source"))), []).append(s)
    return groups


def inspect_source(
    source: str,
    config: SampleConfig | None = None,
    *,
    format: str = "auto",
    options: ReaderOptions | None = None,
    strict: bool = False,
) -> tuple[dict[str, Any], list[AgentSample]]:
    """Everything ``data inspect`` reports, and the samples.

    Args:
        source: a raw source (path or ``"synthetic:N[:SEED]"``) or a prepared cache directory.
        config: sample settings for raw sources.
        format: force a source format.
        options: reader options.
        strict: stop at the first file a reader cannot read, and fail when any file was
            skipped (unrecognised ones too).

    Returns:
        ``(report, samples)``; the report has ``windows``, ``skipped`` (reason -> count),
        ``skipped_files`` (``[path, message]`` of every unreadable or unrecognised file),
        ``future_on_drivable_fraction``, ``future_points`` and ``sources`` (the same per
        source).

    Raises:
        UnreadableFileError: with ``strict``, naming the first unreadable or skipped file.
    """
    from ontrack.data.sources import (
        UnreadableFileError,
        file_message,
        is_cache_dir,
        load_samples,
    )

    raw_config = None if is_cache_dir(source) else config  # a cache has its own settings
    loaded = load_samples(source, raw_config, format=format, options=options, strict=strict)  # type: ignore[arg-type]
    if strict and loaded.skipped_files:
        # The readers stop at an unreadable file; a file no reader recognised is only listed.
        n = len(loaded.skipped_files)
        raise UnreadableFileError(
            f"{file_message(*loaded.skipped_files[0])} ({n} skipped file{'s' if n != 1 else ''} "
            "in all)"
        )
    per, samples, cfg = loaded.counts, loaded.samples, loaded.config
    skipped: Counter[str] = Counter()
    for c in per.values():
        skipped.update(c.skipped)
    inside, total = future_on_drivable(samples)
    sources: dict[str, Any] = {}
    groups = _group(samples)
    for name, c in sorted(per.items()):
        entry = c.to_dict()
        i, t = future_on_drivable(groups.get(name, []))
        entry["future_points"] = t
        entry["future_on_drivable_fraction"] = i / t if t else None
        entry.update(_map_compliance(groups.get(name, []), cfg))
        sources[name] = entry
    report = {
        "source": source,
        "windows": len(samples),
        "scenes": sum(c.scenes for c in per.values()),
        "distinct_windows": len({(s.scenario_id, s.extras.get("current_index")) for s in samples}),
        "skipped": dict(sorted(skipped.items())),
        "skipped_files": loaded.skipped_files,
        "map_undefined": dict(sorted(loaded.map_undefined.items())),
        "future_points": total,
        "future_on_drivable_fraction": inside / total if total else None,
        "sources": sources,
        "listing_skipped": loaded.listing_skipped,
        **_map_compliance(samples, cfg),
    }
    return report, samples


def _error(message: str, code: int = 2, *, strict: bool = False) -> int:
    """Print ``ontrack data inspect: error[ (--strict)]: MESSAGE``; return ``code``."""
    label = "error (--strict)" if strict else "error"
    print(f"ontrack data inspect: {label}: {message}", file=sys.stderr)
    return code


def _print_report(report: dict[str, Any]) -> None:
    frac = report["future_on_drivable_fraction"]
    print(f"{report['windows']} windows from {report['scenes']} scenes")
    print(
        "future on drivable area: "
        + (f"{frac:.4f} of {report['future_points']} points" if frac is not None else "n/a")
    )
    for reason, n in report["skipped"].items():
        print(f"  skipped {reason}: {n}")
    print_skipped_files(report.get("skipped_files", []))
    for name, entry in report["sources"].items():
        f = entry["future_on_drivable_fraction"]
        kinds = ", ".join(f"{k} {n}" for k, n in entry["map_kinds"].items())
        print(
            f"{name}: {entry['scenes']} scenes, {entry['windows']} windows"
            + (f", on drivable {f:.4f}" if f is not None else "")
            + (f", map {kinds}" if kinds else "")
        )


def _inspect(args: argparse.Namespace) -> int:
    from ontrack.data.cache import CacheError
    from ontrack.data.sources import UnreadableFileError

    if args.plot and (Path(args.plot).exists() or Path(args.plot).is_symlink()):
        return _error(f"--plot {args.plot}: already exists; choose a new file (never overwritten)")
    try:
        report, samples = inspect_source(
            args.source,
            config_from_args(args),
            format=args.format,
            options=reader_options(args),
            strict=args.strict,
        )
    except UnreadableFileError as exc:
        return _error(str(exc), 1, strict=True)
    except (FileNotFoundError, ValueError, CacheError) as exc:
        code = _error(str(exc))
        explain_no_samples(exc, args)
        return code
    if args.sample is not None and not 0 <= args.sample < len(samples):
        last = f"0..{len(samples) - 1}" if samples else "none"
        return _error(f"--sample {args.sample} is out of range: {len(samples)} samples ({last})")
    if args.plot and samples:
        from ontrack.viz.plots import plot_sample

        index = args.sample or 0
        try:
            plot_sample(samples[index], args.plot)
        except FileExistsError as exc:
            return _error(str(exc))
        report["plot"] = {"path": str(args.plot), "sample": index}
    if args.json:
        print(json.dumps(report, sort_keys=True))
    else:
        _print_report(report)
    if not samples:
        return _error(f"0 windows from {args.source} (skipped reasons above)", 1)
    return 0


def add_inspect_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``inspect`` to the ``data`` command's subcommands."""
    q = sub.add_parser("inspect", help="count windows and check ground truth against the map")
    q.add_argument("source", help="data path, synthetic:N[:SEED], or a cache directory")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.add_argument("--plot", help="draw one sample to this image file")
    q.add_argument("--sample", type=int, help="which sample --plot draws (default 0)")
    q.add_argument(
        "--strict", action="store_true", help="stop with exit 1 at the first unreadable file"
    )
    add_sample_arguments(q)
    q.set_defaults(handler=_inspect)
