"""The arguments every command that reads a source shares, and what they become.

One place for the options of the commands that cut samples from a source (``data inspect``,
``data prepare``, ``data export``, ``evaluate``, ``plot``): the source format, the nuScenes map
directory and the sample settings (:func:`add_sample_arguments`), the read-cache flags
(:func:`add_read_cache_arguments`), and their translation into a
:class:`~ontrack.data.samples.SampleConfig` (:func:`config_from_args`) and
:class:`~ontrack.data.cache.ReaderOptions` (:func:`reader_options`). Building the parsers imports
no torch; the translations import the data layer when called.

:func:`print_skipped_files` names the files a read skipped; :func:`nuscenes_map_hint` (printed
by :func:`explain_no_samples`) says what to pass when a source gave no sample because its
nuScenes scenes have no map.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ontrack.data.cache import ReaderOptions
    from ontrack.data.samples import SampleConfig

__all__ = [
    "SAMPLE_SETTINGS",
    "add_read_cache_arguments",
    "add_sample_arguments",
    "config_from_args",
    "explain_no_samples",
    "nuscenes_map_hint",
    "print_skipped_files",
    "reader_options",
]

#: The :class:`~ontrack.data.samples.SampleConfig` fields :func:`add_sample_arguments` exposes
#: (``--history-steps`` sets ``history_steps``, ...).
SAMPLE_SETTINGS = (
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
)

#: The warning readers count for a global-frame nuScenes scene read without its map.
_NO_DRIVABLE_AREA = "no drivable area"


def config_from_args(args: argparse.Namespace) -> SampleConfig:
    """The sample settings of parsed arguments: the defaults, changed by the options given."""
    from ontrack.data.samples import SampleConfig

    given = {name: getattr(args, name, None) for name in SAMPLE_SETTINGS}
    return SampleConfig(**{name: value for name, value in given.items() if value is not None})


def reader_options(args: argparse.Namespace) -> ReaderOptions:
    """The reader options of parsed arguments (``--nuscenes-map-root``, made absolute)."""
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


def add_sample_arguments(p: argparse.ArgumentParser, *, read_cache: bool = True) -> None:
    """The source format, ``--nuscenes-map-root`` and the sample settings on a parser.

    Args:
        p: the command's parser.
        read_cache: also add the read-cache flags (:func:`add_read_cache_arguments`).
    """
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


def nuscenes_map_hint(
    source: str, *, format: str = "auto", options: ReaderOptions | None = None
) -> str | None:
    """What to pass when ``source`` gave no sample because its nuScenes scenes have no map.

    Whole nuScenes scenes in the global map frame (the mini scenes) take their drivable area from
    a directory of ``*_drivable_area.json``; without one the reader counts the warning
    ``"no drivable area"`` and every window is skipped. This lists the source and reads its
    first unit again (only when no map directory was given or found), so call it on the error
    path only.

    Returns:
        One line naming ``--nuscenes-map-root``, or None when the source's first unit read
        without that warning (or the source cannot be listed: the error said why).
    """
    from ontrack.data.cache import list_units, read_unit

    if options is not None and options.nuscenes_map_root is not None:
        return None
    try:
        units, _, map_root = list_units(source, format, options)  # type: ignore[arg-type]
        if map_root is not None or not units:
            return None
        _, report = read_unit(units[0], options, None)
    except (OSError, ValueError):
        return None
    if not any(_NO_DRIVABLE_AREA in c.warnings for c in report.sources.values()):
        return None
    return (
        f"hint: the nuScenes scenes of {source} are in the global map frame and take their "
        "drivable area from the map files: pass --nuscenes-map-root DIR (the directory of "
        "*_drivable_area.json, e.g. ../shared/data/nuscenes-drivable-area)"
    )


def print_skipped_files(skipped_files: Sequence[Sequence[str]]) -> None:
    """One line ``  skipped file PATH: REASON`` per ``[path, reason]`` on standard output."""
    from ontrack.data.sources import file_message

    for path, message in skipped_files:
        print(f"  skipped file {file_message(path, message)}")


def explain_no_samples(exc: BaseException, args: argparse.Namespace) -> None:
    """After a command's error line: the :func:`nuscenes_map_hint` of a source without samples.

    Prints the hint on standard error when ``exc`` is a
    :class:`~ontrack.data.counts.NoSamplesError` of ``args.source`` and the hint applies;
    nothing otherwise.
    """
    from ontrack.data.counts import NoSamplesError

    if not isinstance(exc, NoSamplesError):
        return
    hint = nuscenes_map_hint(
        str(args.source), format=getattr(args, "format", "auto"), options=reader_options(args)
    )
    if hint is not None:
        print(hint, file=sys.stderr)
