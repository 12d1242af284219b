"""The ``data`` command line: ``data prepare`` (build a sample cache) and ``data inspect``.

Wire it into a top-level parser with :func:`add_data_commands`; each subcommand sets
``handler``, a function of the parsed :class:`argparse.Namespace` returning an exit code.
:func:`main_for_tests` runs ``data ...`` argument lists directly.

``data inspect SOURCE [--json] [--plot OUT.png]`` reads a raw source (or a prepared cache
directory, recognised by its ``manifest.json``), extracts the samples and reports the windows,
the skipped candidates by reason, and the fraction of the targets' valid ground-truth future
points that lie inside the sample's own (agent-frame, cropped) drivable area or on the road
side of its road edges, measured with :func:`ontrack.contains`; overall, by target type
(pedestrians walk off the road) and per source. It also counts the samples per map kind
(``extras["map_kind"]``) and those with a short history (padded and masked, not skipped).

``data cache-list`` / ``data cache-clear`` show and empty the automatic read cache
(:mod:`ontrack.data.cache.read_cache`); :func:`add_read_cache_arguments` is where every command
that reads raw sources gets ``--read-cache DIR`` / ``--no-read-cache``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    # The parsers are built without torch; the handlers import what they need.
    from ontrack.data.cache import ReaderOptions
    from ontrack.data.samples import AgentSample, SampleConfig

__all__ = [
    "add_data_commands",
    "add_read_cache_arguments",
    "future_on_drivable",
    "inspect_source",
    "main_for_tests",
    "plot_sample",
]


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
    from ontrack.data.batch import AGENT_TYPES

    by_type: dict[str, Any] = {}
    for name in AGENT_TYPES:
        group = [s for s in samples if AGENT_TYPES[int(s.agent_type[0])] == name]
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


def _config_from_args(args: argparse.Namespace) -> SampleConfig:
    from ontrack.data.samples import SampleConfig

    kwargs: dict[str, Any] = {}
    for name in (
        "history_steps",
        "future_steps",
        "window_stride",
        "num_agents",
        "map_radius",
        "target_selection",
        "max_future_centerline_distance",
        "polyline_spacing",
        "polyline_points",
        "max_polylines",
    ):
        value = getattr(args, name, None)
        if value is not None:
            kwargs[name] = value
    return SampleConfig(**kwargs)


def _reader_options(args: argparse.Namespace) -> ReaderOptions:
    from ontrack.data.cache import ReaderOptions

    root = getattr(args, "nuscenes_map_root", None)
    return ReaderOptions(nuscenes_map_root=str(Path(root).resolve()) if root else None)


class _ReadCacheDir(argparse.Action):
    """``--read-cache DIR``: the read cache of this process and the processes it starts."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        import os

        from ontrack.data.cache.read_cache import NO_READ_CACHE_ENV, READ_CACHE_ENV

        setattr(namespace, self.dest, values)
        # Through the environment, so that every reader below the command (and DDP ranks,
        # DataLoader workers) sees it without a parameter in each signature.
        os.environ[READ_CACHE_ENV] = str(Path(str(values)).expanduser().absolute())
        os.environ.pop(NO_READ_CACHE_ENV, None)


class _NoReadCache(argparse.Action):
    """``--no-read-cache``: read raw sources without the read cache (this process and below)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        import os

        from ontrack.data.cache.read_cache import NO_READ_CACHE_ENV

        setattr(namespace, self.dest, True)
        os.environ[NO_READ_CACHE_ENV] = "1"


def add_read_cache_arguments(p: argparse.ArgumentParser, *, bypass: bool = True) -> None:
    """``--read-cache DIR`` (and, with ``bypass``, ``--no-read-cache``) on a command's parser.

    The one place these flags are defined, for every command that reads raw sources
    (``data inspect|export``, ``evaluate``, ``plot``) and for ``data cache-list|cache-clear``.
    Given, they set ``$ONTRACK_CACHE_DIR`` / ``$ONTRACK_NO_READ_CACHE`` for the command.
    """
    g = p.add_argument_group(
        "read cache (a raw source read once is loaded from disk by the next command)"
    )
    flags = g.add_mutually_exclusive_group()
    flags.add_argument(
        "--read-cache",
        metavar="DIR",
        action=_ReadCacheDir,
        help="the read-cache directory (default: $ONTRACK_CACHE_DIR, else "
        "$XDG_CACHE_HOME/ontrack/read, i.e. ~/.cache/ontrack/read)",
    )
    if bypass:
        flags.add_argument(
            "--no-read-cache",
            nargs=0,
            action=_NoReadCache,
            help="read raw sources without the read cache (also: ONTRACK_NO_READ_CACHE=1)",
        )


def _add_sample_arguments(p: argparse.ArgumentParser, *, read_cache: bool = True) -> None:
    from ontrack.data.formats import FORMAT_HELP, SOURCE_FORMATS

    if read_cache:
        add_read_cache_arguments(p)

    p.add_argument(
        "--format",
        choices=SOURCE_FORMATS,
        default="auto",
        help="source format: " + "; ".join(f"{k}: {v}" for k, v in FORMAT_HELP.items()),
    )
    p.add_argument("--nuscenes-map-root", help="directory of nuScenes *_drivable_area.json")
    g = p.add_argument_group("sample settings (defaults: SampleConfig)")
    g.add_argument("--history-steps", type=int)
    g.add_argument("--future-steps", type=int)
    g.add_argument("--window-stride", type=int, help="steps between windows of whole logs")
    g.add_argument("--num-agents", type=int)
    g.add_argument("--map-radius", type=float, help="area/centreline crop radius, metres")
    g.add_argument("--target-selection", choices=("auto", "dataset", "moving_vehicles"))
    g.add_argument(
        "--max-future-centerline-distance",
        type=float,
        help="skip moving vehicles whose future leaves the map coverage (metres from lanes)",
    )
    g.add_argument("--polyline-spacing", type=float)
    g.add_argument("--polyline-points", type=int, help="points per map polyline piece")
    g.add_argument("--max-polylines", type=int)


def _prepare(args: argparse.Namespace) -> int:
    from ontrack.data.cache import CacheError, prepare_cache

    try:
        result = prepare_cache(
            args.source,
            args.out,
            _config_from_args(args),
            format=args.format,
            options=_reader_options(args),
            workers=args.workers,
            shard_index=args.shard_index,
            num_shards=args.num_shards,
            units_per_shard=args.units_per_shard,
            progress=not args.json,
        )
    except (FileExistsError, FileNotFoundError, ValueError, CacheError) as exc:
        print(f"ontrack data prepare: error: {exc}", file=sys.stderr)
        return 2
    out: dict[str, Any] = {
        "path": str(result.path),
        "key": result.key,
        "complete": result.complete,
        "shards_written": result.shards_written,
        "shards_reused": result.shards_reused,
        "samples_written": result.samples_written,
        "seconds": round(result.seconds, 3),
        "windows_per_second": round(result.samples_written / result.seconds, 2)
        if result.seconds > 0
        else None,
    }
    if result.manifest is not None:
        out["windows"] = result.manifest["num_samples"]
        out["skipped"] = result.manifest["skipped"]
        out["sources"] = result.manifest["sources"]
        out["skipped_files"] = [
            item for entry in out["sources"].values() for item in entry.get("skipped_files", [])
        ]
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(f"cache: {result.path}")
        print(
            f"shards written {result.shards_written}, reused {result.shards_reused}, "
            f"{result.samples_written} samples in {result.seconds:.1f} s"
        )
        if result.manifest is None:
            print("incomplete: other shard jobs have not finished (no manifest yet)")
        else:
            print(f"windows: {out['windows']}")
            for reason, n in out["skipped"].items():
                print(f"  skipped {reason}: {n}")
            _print_skipped_files(out)
    if result.manifest is None:
        return 0
    from ontrack.data.sources import file_message

    if args.strict and out["skipped_files"]:
        path, message = out["skipped_files"][0]
        print(
            f"ontrack data prepare: error (--strict): {file_message(path, message)} "
            f"({len(out['skipped_files'])} unreadable files in all)",
            file=sys.stderr,
        )
        return 1
    if out["windows"] == 0:
        print(f"ontrack data prepare: error: 0 windows from {args.source}", file=sys.stderr)
        return 1
    return 0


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
        strict: stop at the first file a reader cannot read.

    Returns:
        ``(report, samples)``; the report has ``windows``, ``skipped`` (reason -> count),
        ``skipped_files`` (``[path, message]`` of every unreadable or unrecognised file),
        ``future_on_drivable_fraction``, ``future_points`` and ``sources`` (the same per
        source).

    Raises:
        UnreadableFileError: with ``strict``, naming the first unreadable file.
    """
    from ontrack.data.sources import is_cache_dir, load_samples

    raw_config = None if is_cache_dir(source) else config  # a cache has its own settings
    loaded = load_samples(source, raw_config, format=format, options=options, strict=strict)  # type: ignore[arg-type]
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


def plot_sample(sample: AgentSample, out: str | Path) -> None:
    """Draw one sample (agent frame) to a new image file (format from its extension).

    Shows the drivable area, centrelines with direction arrows, the other agents' histories,
    the target's history and its ground-truth future (:mod:`ontrack.viz.drawing`).

    Raises:
        FileExistsError: ``out`` exists or another process is writing it (never overwritten).
    """
    from matplotlib.figure import Figure

    from ontrack.io import claim_output_file
    from ontrack.viz.drawing import draw_scene, scene_extent

    fig = Figure(figsize=(7, 7), dpi=110)
    ax = fig.add_subplot()
    window = scene_extent(sample, min_size=100.0)
    draw_scene(ax, sample, window, title=f"{sample.sample_id[:64]} (agent frame, m)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = Path(out)
    with claim_output_file(path, what=f"--plot {path}") as publish:
        publish(lambda f: fig.savefig(f, format=path.suffix.lower().lstrip(".") or "png"))


def _print_skipped_files(report: dict[str, Any]) -> None:
    from ontrack.data.sources import file_message

    for path, message in report.get("skipped_files", []):
        print(f"  skipped file {file_message(path, message)}")


def _inspect(args: argparse.Namespace) -> int:
    from ontrack.data.cache import CacheError
    from ontrack.data.sources import UnreadableFileError

    if args.plot and (Path(args.plot).exists() or Path(args.plot).is_symlink()):
        print(
            f"ontrack data inspect: error: --plot {args.plot}: already exists; choose a new "
            "file (never overwritten)",
            file=sys.stderr,
        )
        return 2
    try:
        report, samples = inspect_source(
            args.source,
            _config_from_args(args),
            format=args.format,
            options=_reader_options(args),
            strict=args.strict,
        )
    except UnreadableFileError as exc:
        print(f"ontrack data inspect: error (--strict): {exc}", file=sys.stderr)
        return 1
    except (FileNotFoundError, ValueError, CacheError) as exc:
        print(f"ontrack data inspect: error: {exc}", file=sys.stderr)
        return 2
    if args.sample is not None and not 0 <= args.sample < len(samples):
        last = f"0..{len(samples) - 1}" if samples else "none"
        print(
            f"ontrack data inspect: error: --sample {args.sample} is out of range: "
            f"{len(samples)} samples ({last})",
            file=sys.stderr,
        )
        return 2
    if args.plot and samples:
        index = args.sample or 0
        try:
            plot_sample(samples[index], args.plot)
        except FileExistsError as exc:
            print(f"ontrack data inspect: error: {exc}", file=sys.stderr)
            return 2
        report["plot"] = {"path": str(args.plot), "sample": index}
    if args.json:
        print(json.dumps(report, sort_keys=True))
    else:
        frac = report["future_on_drivable_fraction"]
        print(f"{report['windows']} windows from {report['scenes']} scenes")
        print(
            "future on drivable area: "
            + (f"{frac:.4f} of {report['future_points']} points" if frac is not None else "n/a")
        )
        for reason, n in report["skipped"].items():
            print(f"  skipped {reason}: {n}")
        _print_skipped_files(report)
        for name, entry in report["sources"].items():
            f = entry["future_on_drivable_fraction"]
            kinds = ", ".join(f"{k} {n}" for k, n in entry["map_kinds"].items())
            print(
                f"{name}: {entry['scenes']} scenes, {entry['windows']} windows"
                + (f", on drivable {f:.4f}" if f is not None else "")
                + (f", map {kinds}" if kinds else "")
            )
    if not samples:
        print(
            f"ontrack data inspect: error: 0 windows from {args.source} (skipped reasons above)",
            file=sys.stderr,
        )
        return 1
    return 0


def _export(args: argparse.Namespace) -> int:
    from ontrack.data.cache import CacheError
    from ontrack.data.export import export_samples

    try:
        result = export_samples(
            args.source,
            args.out,
            _config_from_args(args),
            format=args.format,
            options=_reader_options(args),
            limit=args.limit,
        )
    except (FileExistsError, FileNotFoundError, ValueError, CacheError) as exc:
        print(f"ontrack data export: error: {exc}", file=sys.stderr)
        return 2
    print(f"{result.samples} samples -> {result.path}")
    for reason, n in result.skipped.items():
        print(f"  skipped {reason}: {n}")
    return 0


def _cache_entries(args: argparse.Namespace, clear: bool) -> int:
    from ontrack.data.cache import clear_read_cache, list_read_cache, read_cache_dir

    directory = read_cache_dir(True)
    assert directory is not None  # True: never off
    command = "cache-clear" if clear else "cache-list"
    try:
        entries = clear_read_cache(directory) if clear else list_read_cache(directory)
    except OSError as exc:
        print(f"ontrack data {command}: error: {directory}: {exc}", file=sys.stderr)
        return 2
    total = sum(e.size for e in entries)
    if args.json:
        print(
            json.dumps(
                {
                    "directory": str(directory),
                    "removed" if clear else "entries": [
                        {
                            "path": str(e.path),
                            "source": e.source,
                            "samples": e.num_samples,
                            "bytes": e.size,
                            "created": e.created,
                        }
                        for e in entries
                    ],
                    "bytes": total,
                },
                sort_keys=True,
            )
        )
        return 0
    for e in entries:
        print(f"{e.size / 1e6:9.1f} MB  {e.num_samples:7d} samples  {e.created}  {e.source}")
        print(f"{'':12}{e.path}")
    verb = "removed" if clear else "in"
    print(f"{len(entries)} entries, {total / 1e6:.1f} MB {verb} the read cache {directory}")
    return 0


def _cache_list(args: argparse.Namespace) -> int:
    return _cache_entries(args, clear=False)


def _cache_clear(args: argparse.Namespace) -> int:
    return _cache_entries(args, clear=True)


def add_data_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``data prepare|inspect|export|cache-list|cache-clear`` to a parser's subcommands.

    Args:
        subparsers: the object returned by ``parser.add_subparsers()``.
    """
    data = subparsers.add_parser("data", help="prepare and inspect agent-centric samples")
    sub = data.add_subparsers(dest="data_command", required=True)

    p = sub.add_parser("prepare", help="preprocess a source into a sample cache")
    p.add_argument("source", help="data path, or synthetic:N[:SEED]")
    p.add_argument("--out", required=True, help="cache root (the cache goes to OUT/<key>)")
    p.add_argument("--workers", type=int, default=0, help="worker processes (0: in-process)")
    p.add_argument("--shard-index", type=int, default=0, help="this job's index")
    p.add_argument("--num-shards", type=int, default=1, help="number of parallel jobs")
    p.add_argument("--units-per-shard", type=int, default=32, help="source units per shard")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--strict", action="store_true", help="exit 1 if any file could not be read")
    _add_sample_arguments(p, read_cache=False)
    p.set_defaults(handler=_prepare)

    q = sub.add_parser("inspect", help="count windows and check ground truth against the map")
    q.add_argument("source", help="data path, synthetic:N[:SEED], or a cache directory")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.add_argument("--plot", help="draw one sample to this image file")
    q.add_argument("--sample", type=int, help="which sample --plot draws (default 0)")
    q.add_argument(
        "--strict", action="store_true", help="stop with exit 1 at the first unreadable file"
    )
    _add_sample_arguments(q)
    q.set_defaults(handler=_inspect)

    e = sub.add_parser("export", help="write the samples (keys, world-frame history and future)")
    e.add_argument("source", help="data path, synthetic:N[:SEED], or a cache directory")
    e.add_argument("--out", required=True, help="Parquet file to create (never overwritten)")
    e.add_argument("--limit", type=int, help="export only the first N samples")
    _add_sample_arguments(e)
    e.set_defaults(handler=_export)

    for name, handler, text in (
        ("cache-list", _cache_list, "list the read cache's entries (source, samples, size)"),
        ("cache-clear", _cache_clear, "remove the read cache's entries (nothing else)"),
    ):
        c = sub.add_parser(name, help=text)
        c.add_argument("--json", action="store_true", help="print one JSON object")
        add_read_cache_arguments(c, bypass=False)
        c.set_defaults(handler=handler)


def main_for_tests(argv: Sequence[str]) -> int:
    """Parse ``argv`` (starting with ``"data"``) and run the handler; returns the exit code."""
    parser = argparse.ArgumentParser(prog="ontrack")
    add_data_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv))
    code: int = args.handler(args)
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main_for_tests(sys.argv[1:]))
