"""The reader registry: one format vocabulary for the CLI, ``read_scenes`` and the cache."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from ontrack.cli.data import add_data_commands
from ontrack.data.cache import list_units, read_unit
from ontrack.data.formats import FORMAT_HELP, SOURCE_FORMATS
from ontrack.data.readers import READERS, ReadReport, detect_sources, read_scenes
from ontrack.data.readers.registry import Source, forced_sources, reader_for
from ontrack.data.synthetic import generate_scene


def _format_choices(command: str) -> tuple[str, ...]:
    """The ``--format`` choices of ``ontrack data COMMAND``, read off the parser."""
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    add_data_commands(sub)
    data = sub.choices["data"]
    (data_sub,) = [a for a in data._actions if isinstance(a, argparse._SubParsersAction)]
    parser_of = data_sub.choices[command]
    (fmt,) = [a for a in parser_of._actions if "--format" in a.option_strings]
    assert fmt.choices is not None
    return tuple(fmt.choices)


def test_cli_format_choices_are_the_one_vocabulary() -> None:
    for command in ("prepare", "inspect"):
        assert _format_choices(command) == SOURCE_FORMATS
    assert set(FORMAT_HELP) == set(SOURCE_FORMATS) and SOURCE_FORMATS[0] == "auto"


def test_every_forced_format_has_readers(tmp_path: Path) -> None:
    for fmt in SOURCE_FORMATS[1:]:
        for src in forced_sources(tmp_path, fmt, lambda q: []):
            assert reader_for(src.format).format in READERS
    with pytest.raises(ValueError, match="unknown 'nope'"):
        reader_for("nope")


def test_detection_agrees_with_each_reader(sample_data: Path) -> None:
    sources, _ = detect_sources(sample_data)
    readers = [s for s in sources if s.format != "nuscenes-map"]
    assert readers
    for src in readers:
        # a directory of loose pickles is claimed by the tree search, not by the reader
        if src.format == "scenarionet" and not (src.path / "dataset_summary.pkl").exists():
            continue
        assert reader_for(src.format).detect(src.path) == src


def test_read_scenes_and_cache_read_synthetic_alike() -> None:
    units, skips, _ = list_units("synthetic:3:5")
    assert not skips and len(units) == 3
    report = ReadReport()
    scenes = list(read_scenes("synthetic:3:5", "synthetic", report=report))
    assert [s.scenario_id for s in scenes] == [
        generate_scene(int(u.path)).scenario_id for u in units
    ]
    assert report.total_read == 3
    (one,), rep = read_unit(units[1])
    assert one.scenario_id == scenes[1].scenario_id and rep.total_read == 1


def test_listing_goes_through_the_reader(sample_data: Path) -> None:
    root = sample_data / "nuscenes-prediction-samples"
    units, skips, _ = list_units(root, "scenarionet")
    got, got_skips = READERS["scenarionet"].list_units(Source("scenarionet", root.resolve()))
    assert (units, skips) == (got, got_skips)
    assert len(units) == 43 and all(u.format == "scenarionet" for u in units)
