"""Corrupt or incomplete data is an error, never other numbers: shards, caches, empty sources."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ontrack.cli import main
from ontrack.data.cache import CacheError, SampleDataset, prepare_cache
from ontrack.data.cache import shards as shards_mod
from ontrack.data.sources import NoSamplesError, load_samples

SYN = "synthetic:6:3"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    res = prepare_cache(SYN, tmp_path_factory.mktemp("cache"), units_per_shard=2)
    assert res.complete and res.manifest is not None and len(res.manifest["shards"]) == 3
    return res.path


def _copy(cache: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(cache, tmp_path / cache.name))


def _flip_one_bit(shard: Path) -> None:
    """Flip the lowest bit of the last byte of the ``future`` column's data in ``shard``."""
    data = bytearray(shard.read_bytes())
    column = shards_mod.mmap_npz(shard)["future@masked"].tobytes()
    start = data.find(column)
    assert start >= 0 and data.find(column, start + 1) < 0, "the column's bytes occur once"
    offset = start + len(column) - 1
    data[offset] ^= 1
    shard.write_bytes(bytes(data))


def test_manifest_records_each_shard_digest(cache: Path) -> None:
    manifest = json.loads((cache / "manifest.json").read_text())
    for entry in manifest["shards"]:
        data = (cache / entry["file"]).read_bytes()
        assert entry["sha256"] == hashlib.sha256(data).hexdigest()
        assert entry["size"] == len(data)


def test_a_flipped_bit_in_a_shard_is_an_error_naming_it(cache: Path, tmp_path: Path) -> None:
    path = _copy(cache, tmp_path)
    shard = path / "shard-00001.npz"
    before = np.array(shards_mod.mmap_npz(shard)["future@masked"])
    _flip_one_bit(shard)
    # the flip changes a ground-truth point (and so the scores) while the file still loads
    after = np.array(shards_mod.mmap_npz(shard)["future@masked"])
    assert (before != after).sum() == 1
    with pytest.raises(CacheError, match=r"shard-00001\.npz: sha256 .*cache is corrupt"):
        load_samples(path)
    ds = SampleDataset(path)
    ds[0]  # shard 0 is intact
    with pytest.raises(CacheError, match=r"shard-00001\.npz.*prepare"):
        ds[2]
    with pytest.raises(CacheError, match=r"shard-00001\.npz"):
        ds.split_keys()


def test_a_truncated_shard_is_an_error_naming_it(cache: Path, tmp_path: Path) -> None:
    path = _copy(cache, tmp_path)
    shard = path / "shard-00002.npz"
    shard.write_bytes(shard.read_bytes()[:-10])
    with pytest.raises(CacheError, match=r"shard-00002\.npz: \d+ bytes, the manifest says \d+"):
        load_samples(path)


def test_each_shard_is_hashed_once_per_process(
    cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []
    real = shards_mod.sha256_file

    def counting(path: str | Path) -> str:
        calls.append(Path(path).name)
        return real(path)

    monkeypatch.setattr(shards_mod, "sha256_file", counting)
    ds = SampleDataset(cache, max_open_shards=1)  # every access reopens a shard
    for _ in range(3):
        for i in range(len(ds)):
            ds[i]
    ds.split_keys()
    sub = ds.subset([0, 5])
    sub[0], sub[1]
    assert sorted(calls) == ["shard-00000.npz", "shard-00001.npz", "shard-00002.npz"]


def test_a_killed_prepare_is_an_error_naming_the_directory(cache: Path, tmp_path: Path) -> None:
    path = _copy(cache, tmp_path)
    (path / "manifest.json").unlink()  # what a prepare killed before its end leaves
    with pytest.raises(CacheError, match=rf"{path}: no manifest.json: the cache is incomplete"):
        load_samples(path)
    # and so on the command line, for every command that reads a source
    for argv in (
        ["data", "inspect", str(path)],
        ["data", "export", str(path), "--out", str(tmp_path / "x.parquet")],
    ):
        assert main(argv) == 2, argv
    assert not (tmp_path / "x.parquet").exists()


def test_a_cache_root_is_an_error_naming_its_caches(cache: Path) -> None:
    with pytest.raises(CacheError, match=rf"a cache root, not a cache.*{cache}"):
        load_samples(cache.parent)


@pytest.mark.parametrize("kind", ["empty directory", "unrecognised files", "synthetic:0:1"])
def test_a_source_without_samples_is_an_error(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if kind == "synthetic:0:1":
        source = kind
    else:
        source = str(tmp_path / "src")
        Path(source).mkdir()
        if kind == "unrecognised files":
            (Path(source) / "notes.txt").write_text("hello")
    with pytest.raises(NoSamplesError, match=rf"{source}: "):
        load_samples(source)
    with pytest.raises(NoSamplesError):
        prepare_cache(source, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # refused before anything is written
    capsys.readouterr()
    for argv in (
        ["data", "inspect", source],
        ["data", "export", source, "--out", str(tmp_path / "x.parquet")],
        ["data", "prepare", source, "--out", str(tmp_path / "out")],
    ):
        assert main(argv) == 2, argv
        (err,) = capsys.readouterr().err.strip().splitlines()
        assert source in err and "Traceback" not in err


def test_a_source_whose_units_give_no_sample_is_an_error(tmp_path: Path) -> None:
    from ontrack.data.samples import SampleConfig

    # every synthetic target moves, so a huge displacement threshold skips them all
    config = SampleConfig(target_selection="moving_vehicles", min_future_displacement=1e6)
    with pytest.raises(NoSamplesError, match=r"moves less than min_future_displacement"):
        load_samples("synthetic:2:0", config)
    with pytest.raises(NoSamplesError, match=r"gave no samples.*min_future_displacement"):
        prepare_cache("synthetic:2:0", tmp_path, config)
    (path,) = tmp_path.iterdir()
    with pytest.raises(NoSamplesError, match=rf"{path}: the cache holds no sample"):
        SampleDataset(path)


def test_training_data_from_no_sample_is_an_error(tmp_path: Path) -> None:
    pytest.importorskip("lightning")
    from ontrack.training.datamodule import SampleDataModule

    with pytest.raises(NoSamplesError, match="synthetic:0:1"):
        SampleDataModule("synthetic:0:1").setup()
    module = SampleDataModule("synthetic:0:1", cache_dir=tmp_path)
    with pytest.raises(NoSamplesError, match="synthetic:0:1"):
        module.prepare_data()
