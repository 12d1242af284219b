"""``load_samples``: the same samples and counts from a raw source and from its cache."""

from __future__ import annotations

from pathlib import Path

import pytest

from ontrack.data.cache import prepare_cache
from ontrack.data.samples import SampleConfig
from ontrack.data.sources import is_cache_dir, load_samples


def test_raw_source_and_its_cache_give_the_same_samples(tmp_path: Path, sample_data: Path) -> None:
    source = sample_data / "nuscenes-prediction-samples" / "nuscenes_6"
    raw = load_samples(source)
    assert len(raw.samples) > 0
    ids = [s.sample_id for s in raw.samples]
    assert len(set(ids)) == len(ids)
    result = prepare_cache(source, tmp_path / "cache")
    assert is_cache_dir(result.path) and not is_cache_dir(source)
    cached = load_samples(result.path)
    assert [s.sample_id for s in cached.samples] == ids
    assert cached.config == raw.config
    assert cached.skipped == raw.skipped
    with pytest.raises(ValueError, match="other sample settings"):
        load_samples(result.path, SampleConfig(future_steps=30))


def test_limit_and_synthetic_ids() -> None:
    loaded = load_samples("synthetic:5:3", limit=3)
    assert len(loaded.samples) == 3
    again = load_samples("synthetic:5:3")
    assert [s.sample_id for s in again.samples[:3]] == [s.sample_id for s in loaded.samples]
    with pytest.raises(ValueError, match="limit: expected a positive"):
        load_samples("synthetic:5:3", limit=0)


def test_reading_a_raw_source_shows_its_progress_when_asked(
    sample_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = sample_data / "waymo-scenarionet"
    quiet = load_samples(source, progress=False)
    assert capsys.readouterr().err == ""  # nor a word of the read cache
    shown = load_samples(source, progress=True, read_cache=False)
    err = capsys.readouterr().err
    assert f"reading {source}" in err and f"{len(shown.samples)} samples" in err
    assert [s.sample_id for s in shown.samples] == [s.sample_id for s in quiet.samples]
