"""ScenarioNet dataset directories: their index files, listing and reading every scenario.

A converted dataset is a directory holding ``dataset_summary.pkl`` (file name -> metadata) and
``dataset_mapping.pkl`` (file name -> sub-folder, relative to the directory), usually with the
scenario files in worker sub-folders. A directory of loose ``*.pkl`` files without index files
is a dataset too.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from ontrack.data.errors import DataFormatError
from ontrack.data.readers.report import ReadReport
from ontrack.data.readers.scenarionet.loading import load_pickle
from ontrack.data.readers.scenarionet.options import ScenarioNetOptions
from ontrack.data.readers.scenarionet.scenario import SOURCE_NAME, read_scenarionet_pickle
from ontrack.data.scene import Scene

__all__ = [
    "INDEX_FILES",
    "ScenarioNetIndex",
    "discover_scenarionet_dirs",
    "index_scenarionet_dir",
    "is_scenarionet_dir",
    "iter_scenarionet_dir",
]

SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"
INDEX_FILES = (SUMMARY_FILE, MAPPING_FILE)


@dataclass(frozen=True)
class ScenarioNetIndex:
    """Files of a ScenarioNet dataset directory, as its index files list them.

    Attributes:
        root: the dataset directory.
        files: scenario files listed by the index, in index order (may not exist: see
            ``missing``).
        missing: listed files that do not exist.
        unindexed: ``.pkl`` files found in the directory tree that no index lists.
        index_files: the index files used (empty for a directory of loose pickles).
    """

    root: Path
    files: tuple[Path, ...]
    missing: tuple[Path, ...] = ()
    unindexed: tuple[Path, ...] = ()
    index_files: tuple[Path, ...] = field(default_factory=tuple)


def is_scenarionet_dir(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a directory with a ScenarioNet index file at its top level."""
    p = Path(path)
    return p.is_dir() and any((p / f).is_file() for f in INDEX_FILES)


def index_scenarionet_dir(
    root: str | os.PathLike[str], trusted: bool = False, recurse_unindexed: bool = True
) -> ScenarioNetIndex:
    """List the scenario files of a ScenarioNet dataset directory.

    ``dataset_mapping.pkl`` (file -> sub-folder, ``""`` = the directory itself) gives the
    locations; ``dataset_summary.pkl`` (file -> metadata) lists files in the directory itself when
    there is no mapping. With both, the mapping's order is used and files only in the summary are
    looked up in the directory itself. With neither, every ``*.pkl`` in the directory (not
    recursively) is a scenario.

    Args:
        root: dataset directory.
        trusted: unpickle the index files without the allow-list.
        recurse_unindexed: also search sub-folders for ``.pkl`` files no index lists.

    Returns:
        The index.

    Raises:
        NotADirectoryError: if ``root`` is not a directory.
        DataFormatError: if an index file is corrupt or not a dict.
    """
    r = Path(root)
    if not r.is_dir():
        raise NotADirectoryError(str(r))
    used: list[Path] = []
    mapping: dict[str, str] = {}
    summary_names: list[str] = []
    if (r / MAPPING_FILE).is_file():
        m = load_pickle(r / MAPPING_FILE, trusted)
        if not isinstance(m, Mapping):
            raise DataFormatError(r / MAPPING_FILE, "<root>", "a dict", type(m).__name__)
        mapping = {str(k): str(v) for k, v in m.items()}
        used.append(r / MAPPING_FILE)
    if (r / SUMMARY_FILE).is_file():
        s = load_pickle(r / SUMMARY_FILE, trusted)
        if not isinstance(s, Mapping):
            raise DataFormatError(r / SUMMARY_FILE, "<root>", "a dict", type(s).__name__)
        summary_names = [str(k) for k in s]
        used.append(r / SUMMARY_FILE)

    files: list[Path] = []
    if used:
        names = list(mapping) + [n for n in summary_names if n not in mapping]
        for name in names:
            files.append(r / mapping.get(name, "") / name)
    else:
        files = sorted(f for f in r.glob("*.pkl") if f.name not in INDEX_FILES)

    listed = {f.resolve() for f in files}
    missing = tuple(f for f in files if not f.is_file())
    pattern = "**/*.pkl" if recurse_unindexed else "*.pkl"
    unindexed = tuple(
        sorted(
            f
            for f in r.glob(pattern)
            if f.name not in INDEX_FILES and f.resolve() not in listed and f.is_file()
        )
    )
    return ScenarioNetIndex(r, tuple(files), missing, unindexed, tuple(used))


def discover_scenarionet_dirs(root: str | os.PathLike[str]) -> list[Path]:
    """Find the ScenarioNet dataset directories in a directory tree.

    A directory with an index file (:data:`INDEX_FILES`) is one dataset; its sub-folders are not
    searched further (the index covers them, and files it does not list are reported by
    :func:`iter_scenarionet_dir`). A directory without index files but with ``*.pkl`` files is a
    dataset of loose pickles, and its sub-folders are searched too. Other directories are
    searched recursively, in sorted order.

    Args:
        root: a directory.

    Returns:
        Dataset directories, in sorted depth-first order.
    """
    r = Path(root)
    if is_scenarionet_dir(r):
        return [r]
    out: list[Path] = []
    if any(f.is_file() for f in r.glob("*.pkl")):
        out.append(r)
    for sub in sorted(p for p in r.iterdir() if p.is_dir()):
        out.extend(discover_scenarionet_dirs(sub))
    return out


def iter_scenarionet_dir(
    root: str | os.PathLike[str],
    options: ScenarioNetOptions | None = None,
    report: ReadReport | None = None,
    on_error: Literal["skip", "raise"] = "skip",
    source_name: str = SOURCE_NAME,
) -> Iterator[Scene]:
    """Read every scenario of a ScenarioNet dataset directory.

    Files come from :func:`index_scenarionet_dir`. Each problem is counted in ``report`` under
    ``source_name``: listed files that do not exist (``"missing file"``), ``.pkl`` files no index
    lists (``"not in dataset index"``: they are not read, since a partial index usually means
    they belong to another split), and files that fail to convert (``"DataFormatError"``), the
    latter only when ``on_error == "skip"``. Repairs inside read scenes are added too.

    Args:
        root: dataset directory (with or without index files).
        options: conversion options.
        report: where to count; a fresh one is used (and discarded) if None.
        on_error: ``"skip"`` counts and continues on a bad file; ``"raise"`` re-raises.
        source_name: key in the report.

    Yields:
        Scenes in index order.

    Raises:
        DataFormatError: on a bad file when ``on_error == "raise"``, or a corrupt index file.
    """
    rep = report if report is not None else ReadReport()
    idx = index_scenarionet_dir(root, trusted=(options or ScenarioNetOptions()).trusted)
    rep.counts(source_name)
    for f in idx.unindexed:
        rep.add_skip(source_name, "not in dataset index", f)
    missing = set(idx.missing)
    for f in idx.files:
        if f in missing:
            if on_error == "raise":
                raise FileNotFoundError(str(f))
            rep.add_skip(source_name, "missing file", f)
            continue
        try:
            scene = read_scenarionet_pickle(f, options)
        except DataFormatError as exc:
            if on_error == "raise":
                raise
            rep.add_skip(source_name, "DataFormatError", f, str(exc))
            continue
        rep.add_read(source_name, scene.attributes.get("repairs"))
        yield scene
