"""The automatic read cache of ``load_samples``: same samples and counts as a raw read, kept
only while the files and settings are the same, never misread, one writer at a time."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ontrack.cli import main
from ontrack.data.cache import (
    ReaderOptions,
    clear_read_cache,
    default_read_cache_dir,
    list_read_cache,
    prepare_cache,
    read_cache_dir,
)
from ontrack.data.cache.read_cache import ENTRY_FILE, NO_READ_CACHE_ENV, READ_CACHE_ENV
from ontrack.data.counts import NoSamplesError
from ontrack.data.sources import LoadedSamples, UnreadableFileError, load_samples


def _same_value(a: Any, b: Any, where: str) -> None:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same_value(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_value(x, y, f"{where}[{i}]")
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def _assert_same_loaded(raw: LoadedSamples, other: LoadedSamples) -> None:
    """Samples (every field, dtypes included), counts (in order), listing skips, settings."""
    assert len(other.samples) == len(raw.samples) > 0
    for i, (a, b) in enumerate(zip(raw.samples, other.samples, strict=True)):
        for f in fields(a):
            _same_value(getattr(a, f.name), getattr(b, f.name), f"sample {i}.{f.name}")
    assert other.counts == raw.counts
    assert list(other.counts) == list(raw.counts)
    assert [c.skipped_files for c in other.counts.values()] == [
        c.skipped_files for c in raw.counts.values()
    ]
    assert other.listing_skipped == raw.listing_skipped
    assert other.config == raw.config


def _entries(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if (p / ENTRY_FILE).is_file())


#: One source of each reader (the first log, two of the eight whole nuScenes scenes: enough to
#: check every reader's samples, in less time than the whole tree).
REAL_SOURCES = {
    "nuscenes-prediction": ("nuscenes-prediction-samples", False),
    "nuscenes-mini-with-map": ("nuscenes-mini-scenes/nuscenes_0", True),
    "av2-scenario": ("argoverse2/forecasting_scenarios", False),
    "av2-log": ("argoverse2/logs/*", False),
    "waymo": ("waymo-scenarionet", False),
}


@pytest.mark.parametrize("name", sorted(REAL_SOURCES))
def test_second_load_equals_a_raw_read_on_each_real_source(
    name: str, sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, with_map = REAL_SOURCES[name]
    source = sorted(sample_data.glob(path))[0]
    options = ReaderOptions(
        nuscenes_map_root=str(sample_data / "nuscenes-drivable-area") if with_map else None
    )
    raw = load_samples(source, options=options, read_cache=False, progress=False)
    first = load_samples(source, options=options, read_cache=tmp_path, progress=True)
    (entry,) = _entries(tmp_path)
    assert f"writing read cache {entry}" in capsys.readouterr().err
    second = load_samples(source, options=options, read_cache=tmp_path, progress=True)
    err = capsys.readouterr().err
    assert f"read cache: hit {entry}" in err and "writing" not in err
    _assert_same_loaded(raw, first)
    _assert_same_loaded(raw, second)
    assert _entries(tmp_path) == [entry]  # nothing else left: no staging, no lock
    assert sorted(p.name for p in tmp_path.iterdir()) == [entry.name]
    record = json.loads((entry / ENTRY_FILE).read_text())
    assert record["source"] == str(source) and record["num_samples"] == len(raw.samples)


def test_writing_an_entry_leaves_torch_threads_alone(small_source: Path, tmp_path: Path) -> None:
    """A command's own work (a model's predictions) runs as it would without the read cache."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        load_samples(small_source, read_cache=tmp_path / "read")
        assert len(_entries(tmp_path / "read")) == 1 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


def test_loading_chosen_samples_gives_those_of_a_whole_read(
    small_source: Path, tmp_path: Path
) -> None:
    """``sample_ids`` keeps the chosen samples (source order) on every path; counts stay whole."""
    whole = load_samples(small_source, read_cache=False, progress=False)
    chosen = [whole.samples[11].sample_id, whole.samples[2].sample_id, "not/a@sample"]
    expected = LoadedSamples(
        samples=[whole.samples[2], whole.samples[11]],
        counts=whole.counts,
        listing_skipped=whole.listing_skipped,
        config=whole.config,
    )
    prepared = prepare_cache(small_source, tmp_path / "prepared", progress=False).path
    for read_cache in (False, tmp_path / "read", tmp_path / "read"):  # raw, miss, hit
        got = load_samples(small_source, read_cache=read_cache, sample_ids=chosen)
        _assert_same_loaded(expected, got)
    got = load_samples(prepared, sample_ids=chosen)
    assert [s.sample_id for s in got.samples] == [s.sample_id for s in expected.samples]
    assert load_samples(small_source, read_cache=tmp_path / "read", sample_ids=[]).samples == []
    # ``limit`` first, then the selection, read or prepared
    for source in (small_source, prepared):
        got = load_samples(source, read_cache=False, limit=3, sample_ids=chosen)
        assert [s.sample_id for s in got.samples] == [chosen[1]]
    # a source without any sample is an error whatever the selection
    empty = tmp_path / "unreadable"
    empty.mkdir()
    (empty / "sd_waymo_broken.pkl").write_bytes(b"not a pickle")
    for ids in (None, chosen):
        with pytest.raises(NoSamplesError):
            load_samples(empty, read_cache=tmp_path / "read", sample_ids=ids)


@pytest.fixture
def small_source(sample_data: Path, tmp_path: Path) -> Path:
    """A copy of the Waymo samples (two scenario pickles and their index) that tests may touch."""
    copy = tmp_path / "waymo"
    shutil.copytree(sample_data / "waymo-scenarionet", copy)
    return copy


def test_touching_a_file_or_changing_a_setting_reads_again(
    small_source: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "read"
    first = load_samples(small_source, read_cache=cache, progress=True)
    load_samples(small_source, read_cache=cache, progress=True)
    assert "read cache: hit" in capsys.readouterr().err
    pickle = sorted(small_source.rglob("sd_*.pkl"))[0]
    stat = pickle.stat()
    os.utime(pickle, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    touched = load_samples(small_source, read_cache=cache, progress=True)
    err = capsys.readouterr().err
    assert "writing read cache" in err and "hit" not in err
    assert len(_entries(cache)) == 2
    _assert_same_loaded(first, touched)
    # an unrecognised file changes the listing's skips: a new entry too
    (small_source / "notes.txt").write_text("not data")
    with_note = load_samples(small_source, read_cache=cache, progress=False)
    assert len(_entries(cache)) == 3
    assert with_note.listing_skipped == [
        ["other", "unrecognised file", str(small_source / "notes.txt")]
    ]
    raw = load_samples(small_source, read_cache=False, progress=False)
    _assert_same_loaded(raw, with_note)
    from ontrack.data.samples import SampleConfig

    other = load_samples(small_source, SampleConfig(num_agents=4), read_cache=cache)
    assert len(_entries(cache)) == 4 and other.config.num_agents == 4


def _damage_shard(entry: Path) -> None:
    shard = sorted(entry.glob("shard-*.npz"))[0]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage",
    [
        _damage_shard,
        lambda entry: (entry / "manifest.json").unlink(),
        lambda entry: (entry / ENTRY_FILE).write_text("{"),
    ],
    ids=["flipped-byte", "no-manifest", "bad-entry-file"],
)
def test_a_damaged_entry_is_never_misread_and_is_written_again(
    damage: Any, small_source: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "read"
    raw = load_samples(small_source, read_cache=False, progress=False)
    load_samples(small_source, read_cache=cache, progress=False)
    (entry,) = _entries(cache)
    damage(entry)
    again = load_samples(small_source, read_cache=cache, progress=False)
    err = capsys.readouterr().err
    assert f"read cache: {entry} cannot be used" in err and "writing it again" in err
    _assert_same_loaded(raw, again)
    assert _entries(cache) == [entry]
    third = load_samples(small_source, read_cache=cache, progress=True)
    assert f"read cache: hit {entry}" in capsys.readouterr().err
    _assert_same_loaded(raw, third)


def test_limited_and_synthetic_reads_write_nothing(small_source: Path, tmp_path: Path) -> None:
    cache = tmp_path / "read"
    limited = load_samples(small_source, limit=3, read_cache=cache)
    assert len(limited.samples) == 3 and not cache.exists()
    load_samples("synthetic:4:1", read_cache=cache)
    assert not cache.exists()
    full = load_samples(small_source, read_cache=cache)
    again = load_samples(small_source, limit=3, read_cache=cache)  # read, not the entry
    assert [s.sample_id for s in again.samples] == [s.sample_id for s in full.samples[:3]]


def test_strict_reads_raise_as_without_the_cache(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "mixed"
    source.mkdir()
    for pickle in sorted((sample_data / "nuscenes-prediction-samples").rglob("sd_*.pkl"))[:3]:
        shutil.copy(pickle, source / pickle.name)
    (source / "sd_broken.pkl").write_bytes(b"not a pickle")
    cache = tmp_path / "read"
    with pytest.raises(UnreadableFileError) as without:
        load_samples(source, strict=True, read_cache=False)
    lenient = load_samples(source, read_cache=cache)  # writes the entry, counting the file
    assert any("sd_broken.pkl" in path for path, _ in lenient.skipped_files)
    with pytest.raises(UnreadableFileError) as through:
        load_samples(source, strict=True, read_cache=cache, progress=True)
    assert "read cache: hit" in capsys.readouterr().err
    assert str(through.value) == str(without.value)
    (source / "sd_broken.pkl").unlink()
    strict = load_samples(source, strict=True, read_cache=cache)
    assert len(_entries(cache)) == 2 and strict.skipped_files == []


_WORKER = textwrap.dedent(
    """
    import hashlib, json, sys, time
    from dataclasses import fields
    from pathlib import Path
    import numpy as np
    from ontrack.data.sources import load_samples

    source, cache, ready, me, other = sys.argv[1:]
    Path(ready, me).touch()
    while not Path(ready, other).exists():  # both start reading at once
        time.sleep(0.005)
    loaded = load_samples(source, read_cache=cache, progress=True)
    digest = hashlib.sha256()

    def add(value):  # every field and extra, dict keys in sorted order
        if isinstance(value, np.ndarray):
            digest.update(str(value.dtype).encode() + value.tobytes())
        elif isinstance(value, dict):
            for k in sorted(value):
                digest.update(k.encode())
                add(value[k])
        else:
            digest.update(repr(value).encode())

    for s in loaded.samples:
        for f in fields(s):
            add(getattr(s, f.name))
    print(json.dumps({"samples": len(loaded.samples), "digest": digest.hexdigest()}))
    """
)


def test_two_processes_at_once_both_get_the_samples_and_one_writes(
    small_source: Path, tmp_path: Path
) -> None:
    source = small_source
    cache, ready = tmp_path / "read", tmp_path / "ready"
    ready.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, str(source), str(cache), str(ready), me, other],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for me, other in (("a", "b"), ("b", "a"))
    ]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err[-2000:] for _, err in outputs]
    raw = load_samples(source, read_cache=False, progress=False)
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    assert results[0] == results[1] and results[0]["samples"] == len(raw.samples)
    errs = [err for _, err in outputs]
    assert sum("writing read cache" in err for err in errs) == 1, errs
    assert sum("being written by another process" in err for err in errs) == 1, errs
    (entry,) = _entries(cache)
    assert sorted(p.name for p in cache.iterdir()) == [entry.name]
    _assert_same_loaded(raw, load_samples(source, read_cache=cache, progress=False))


def test_where_the_cache_is(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(READ_CACHE_ENV, raising=False)
    monkeypatch.delenv(NO_READ_CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert default_read_cache_dir() == tmp_path / "xdg" / "ontrack" / "read"
        monkeypatch.delenv("XDG_CACHE_HOME")
        assert default_read_cache_dir() == Path.home() / ".cache" / "ontrack" / "read"
    assert read_cache_dir() == default_read_cache_dir()
    monkeypatch.setenv(READ_CACHE_ENV, str(tmp_path / "mine"))
    assert read_cache_dir() == tmp_path / "mine"
    assert read_cache_dir(tmp_path / "given") == tmp_path / "given"
    monkeypatch.setenv(NO_READ_CACHE_ENV, "1")
    assert read_cache_dir() is None and read_cache_dir(False) is None
    assert read_cache_dir(True) == tmp_path / "mine"


def test_command_line_flags_choose_or_bypass_the_cache(
    small_source: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    default, given = tmp_path / "default", tmp_path / "given"
    monkeypatch.setenv(READ_CACHE_ENV, str(default))
    monkeypatch.setenv(NO_READ_CACHE_ENV, "0")  # what the flags set is undone after the test
    assert main(["data", "inspect", str(small_source), "--json", "--no-read-cache"]) == 0
    assert not default.exists()
    monkeypatch.setenv(NO_READ_CACHE_ENV, "0")
    assert main(["data", "inspect", str(small_source), "--json"]) == 0
    assert len(_entries(default)) == 1
    out = tmp_path / "samples.parquet"
    code = main(
        ["data", "export", str(small_source), "--out", str(out), "--read-cache", str(given)]
    )
    assert code == 0 and out.is_file() and len(_entries(given)) == 1
    with pytest.raises(SystemExit):  # one or the other
        main(["data", "inspect", "x", "--read-cache", "d", "--no-read-cache"])


def test_cache_clear_removes_only_read_cache_entries(
    small_source: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "read"
    load_samples(small_source, read_cache=cache)
    prepared = prepare_cache("synthetic:3:1", cache)  # a user's prepared cache in the same place
    (cache / "notes.txt").write_text("mine")
    stale = cache / ".staging-0123456789abcdef0123-99999999"
    (stale / "x").mkdir(parents=True)
    listed = list_read_cache(cache)
    assert [e.path for e in listed] == _entries(cache) and len(listed) == 1
    assert main(["data", "cache-list", "--read-cache", str(cache), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert [e["path"] for e in shown["entries"]] == [str(listed[0].path)]
    assert shown["bytes"] == listed[0].size > 0
    assert main(["data", "cache-clear", "--read-cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert f"1 entries, {listed[0].size / 1e6:.1f} MB removed" in out
    assert _entries(cache) == [] and not stale.exists()
    assert (cache / "notes.txt").read_text() == "mine"
    assert (prepared.path / "manifest.json").is_file()
    assert clear_read_cache(tmp_path / "absent") == []
