"""The compact cache (format 5): samples and batches read back exactly as cut from the source.

Every source of the shared sample data and a synthetic one is prepared; each sample read back
equals the one :func:`~ontrack.data.sources.load_samples` cuts from the raw source bit for bit
(dtype, shape, bytes, extras), and so do the collated batches.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from ontrack.data import schema
from ontrack.data.cache import (
    CacheError,
    ReaderOptions,
    SampleDataset,
    prepare_cache,
    sample_from_arrays,
    samples_to_arrays,
)
from ontrack.data.cache.shards import differing_fields, encode_extras
from ontrack.data.samples import AgentSample, SampleConfig, SceneContext, collate_samples
from ontrack.data.samples import extract_samples as cut
from ontrack.data.sources import load_samples
from ontrack.data.synthetic import generate_scene

#: name -> (source under the sample data or a synthetic spec, nuScenes map directory).
SOURCES = {
    "argoverse2": ("argoverse2", None),
    "nuscenes-prediction": ("nuscenes-prediction-samples", None),
    "nuscenes-mini": ("nuscenes-mini-scenes", "nuscenes-drivable-area"),
    "waymo": ("waymo-scenarionet", None),
    "synthetic": ("synthetic:40:3", None),
}


def _equal_batch_values(a: Any, b: Any, name: str) -> None:
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), name
    elif hasattr(a, "_tensors"):  # map containers
        for key, tensor in a._tensors().items():
            _equal_batch_values(tensor, getattr(b, key), f"{name}.{key}")
    elif name == "extras":  # JSON-able dicts that may hold arrays
        assert [encode_extras(x) for x in a] == [encode_extras(y) for y in b], name
    else:
        assert a == b, name


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_cache_reads_back_the_raw_samples_and_batches(
    name: str, sample_data: Path, tmp_path: Path
) -> None:
    source, maps = SOURCES[name]
    path = source if source.startswith("synthetic:") else str(sample_data / source)
    options = ReaderOptions(nuscenes_map_root=str(sample_data / maps) if maps else None)
    res = prepare_cache(path, tmp_path, options=options, units_per_shard=8)
    raw = load_samples(path, options=options, read_cache=False).samples  # the files themselves
    ds = SampleDataset(res.path)
    assert len(ds) == len(raw) > 0
    back = ds.__getitems__(list(range(len(ds))))
    for i, (got, want) in enumerate(zip(back, raw, strict=True)):
        assert differing_fields(got, want) == [], (name, i)
    assert all(differing_fields(ds[i], raw[i]) == [] for i in (0, len(ds) - 1))
    for start in range(0, len(raw), 32):
        mine = collate_samples(back[start : start + 32])
        theirs = collate_samples(raw[start : start + 32])
        for field in schema.batch_field_names():
            _equal_batch_values(getattr(mine, field), getattr(theirs, field), field)


def test_map_rows_missing_from_the_context_are_stored_inline() -> None:
    cfg = SampleConfig()
    scene, other = generate_scene(11), generate_scene(12)
    samples, _ = cut(scene, cfg)
    assert samples
    wrong = SceneContext.build(other, cfg)  # another scene's map: no row of these samples
    for contexts in ([wrong] * len(samples), [None] * len(samples), None):
        arrays = samples_to_arrays(samples, cfg, contexts)
        assert "polyline@inline" in arrays and "area@inline" in arrays
        for i, s in enumerate(samples):
            assert differing_fields(sample_from_arrays(arrays, i), s) == []
    right = SceneContext.build(scene, cfg)
    arrays = samples_to_arrays(samples * 3, cfg, [right] * (3 * len(samples)))
    assert "polyline@run_start" in arrays  # shared rows are referenced, once per shard
    for i, s in enumerate(samples * 3):
        assert differing_fields(sample_from_arrays(arrays, i), s) == []


def test_a_cache_of_an_older_format_must_be_prepared_again(tmp_path: Path) -> None:
    res = prepare_cache("synthetic:2:1", tmp_path)
    manifest = json.loads((res.path / "manifest.json").read_text())
    manifest["format_version"] = 4
    (res.path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CacheError, match=r"format_version 4, this ontrack reads 5.*prepare"):
        SampleDataset(res.path)
    with pytest.raises(CacheError, match="prepare the cache again"):
        load_samples(res.path)


def test_a_read_cache_entry_of_an_older_format_is_written_again(
    sample_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An entry that reads as format 4 is never loaded: it is written again, in format 5."""
    source = sample_data / "waymo-scenarionet"
    raw = load_samples(source, read_cache=False).samples
    load_samples(source, read_cache=tmp_path)
    (manifest_path,) = tmp_path.glob("*/manifest.json")
    manifest = json.loads(manifest_path.read_text())
    assert manifest["format_version"] == 5
    manifest["format_version"] = 4
    manifest_path.write_text(json.dumps(manifest))
    capsys.readouterr()
    again = load_samples(source, read_cache=tmp_path).samples
    err = capsys.readouterr().err
    assert "cannot be used" in err and "format_version 4, this ontrack reads 5" in err
    assert json.loads(manifest_path.read_text())["format_version"] == 5
    assert len(again) == len(raw) == 16
    assert all(differing_fields(a, b) == [] for a, b in zip(again, raw, strict=True))


def test_compact_columns_hold_no_padding() -> None:
    cfg = SampleConfig()
    samples: list[AgentSample] = cut(generate_scene(4), cfg)[0]
    arrays = samples_to_arrays(samples, cfg)
    valid = sum(int(s.polyline_valid.sum()) for s in samples)
    assert arrays["polyline@inline"].shape == (valid, 4)
    assert arrays["polyline_type@int8"].dtype == np.int8
    assert arrays["agent_valid@bits"].dtype == np.uint8


def test_the_loader_heading_wrap_is_numpys_bit_for_bit() -> None:
    from ontrack.data.cache._kernels import _wrap_angle
    from ontrack.geometry.frames import wrap_angle

    rng = np.random.default_rng(0)
    edges = [0.0, -0.0, np.pi, -np.pi, 2 * np.pi, -2 * np.pi, 3 * np.pi, -3 * np.pi, 1e-300]
    angles = np.concatenate([edges, np.nextafter(edges, 10), rng.uniform(-12, 12, 5000)])
    want = wrap_angle(angles)
    got = np.array([_wrap_angle(float(a)) for a in angles])
    assert got.tobytes() == want.tobytes()


def test_find_rows_takes_the_first_equal_row_and_reports_a_missing_one() -> None:
    from ontrack.data.cache._kernels import find_rows

    rows = np.random.default_rng(1).integers(0, 2**32, (500, 3), dtype=np.uint32)
    rows[400] = rows[7]
    found = find_rows(rows, rows[[3, 400, 499]])
    assert found is not None and found.tolist() == [3, 7, 499]
    assert find_rows(rows, np.zeros((1, 3), np.uint32)) is None
    empty = find_rows(rows[:0], rows[:0])
    assert empty is not None and len(empty) == 0


def test_a_shard_whose_offsets_or_runs_overrun_is_refused_when_opened() -> None:
    """Offsets and runs are checked once, against the arrays they index, before any decode."""
    cfg = SampleConfig()
    scene = generate_scene(11)
    samples = cut(scene, cfg)[0]
    inline = samples_to_arrays(samples, cfg)
    world = samples_to_arrays(
        samples * 3, cfg, [SceneContext.build(scene, cfg)] * (3 * len(samples))
    )
    assert "area@inline" in inline and "polyline@run_start" in world
    past_end = dict(inline)
    past_end["area@inline_offsets"] = inline["area@inline_offsets"] + 1  # one row past the end
    with pytest.raises(ValueError, match="'area@inline_offsets'"):
        sample_from_arrays(past_end, 0)
    outside = dict(world)
    outside["polyline@run_start"] = world["polyline@run_start"] + len(world["polyline@world0"])
    with pytest.raises(ValueError, match=r"polyline.*runs outside"):
        sample_from_arrays(outside, 0)
    fewer = dict(world)  # the first sample's entries moved to the second (same total)
    fewer["agent_valid@offsets"] = world["agent_valid@offsets"].copy()
    fewer["agent_valid@offsets"][1] = 0
    with pytest.raises(ValueError, match="counts differ from 'agent_valid'"):
        sample_from_arrays(fewer, 0)
