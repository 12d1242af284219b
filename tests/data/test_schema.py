"""The one table of sample fields agrees with the typed dataclasses and with what is produced."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ontrack.data import schema
from ontrack.data.batch import AgentBatch
from ontrack.data.cache import sample_from_arrays, samples_to_arrays
from ontrack.data.cache.compact import MAP_GROUPS
from ontrack.data.samples import AgentSample, SampleConfig, collate_samples, extract_samples
from ontrack.data.samples import collate as collate_mod
from ontrack.data.synthetic import generate_scene

# The annotation each dtype is written with on AgentSample (string annotations: the module uses
# ``from __future__ import annotations``).
_SAMPLE_ANNOTATION = {
    ("float32", True): "Float32Array",
    ("float64", True): "FloatArray",
    ("int64", True): "IntArray",
    ("bool", True): "BoolArray",
    ("float64", False): "float",
    ("str", False): "str",
    ("object", False): "dict[str, Any]",
}


def test_sample_dataclass_matches_table() -> None:
    got = [(f.name, f.type) for f in dataclasses.fields(AgentSample)]
    want = [
        (f.name, _SAMPLE_ANNOTATION[(f.dtype, bool(f.shape) or f.kind in ("fixed", "ragged"))])
        for f in schema.FIELDS
    ]
    assert got == want


def test_batch_dataclass_matches_table() -> None:
    assert tuple(f.name for f in dataclasses.fields(AgentBatch)) == schema.batch_field_names()
    assert schema.batch_field_names()[12:14] == ("area", "centerlines")


def test_every_ragged_group_has_a_collator() -> None:
    assert set(collate_mod._RAGGED_COLLATORS) == set(schema.RAGGED_GROUPS)
    for f in schema.fields_of_kind("ragged"):
        assert f.group in schema.RAGGED_GROUPS and f.shape[0] in ("E", "C"), f.name


def test_real_samples_have_the_table_shapes_and_dtypes() -> None:
    cfg = SampleConfig(num_agents=5, history_steps=7, future_steps=9, max_polylines=11)
    got, _ = extract_samples(generate_scene(3), cfg)
    assert got
    for s in got:
        for f in schema.fields_of_kind("fixed", "ragged", "pose"):
            value = np.asarray(getattr(s, f.name))
            length = value.shape[0] if f.kind == "ragged" else 0
            assert value.shape == schema.resolve_shape(f, cfg, length), f.name
            assert value.dtype == np.dtype(f.dtype), f.name
    # hand check of the symbols on one field: (N, H, 2) with N=5, H=7
    assert got[0].agent_position.shape == (5, 7, 2)


def test_shard_columns_and_batch_follow_the_table() -> None:
    cfg = SampleConfig()
    got, _ = extract_samples(generate_scene(5), cfg)
    arrays = samples_to_arrays(got, cfg)
    # every field has its column(s): its name, "<name>@<codec>" or its map group's
    stored = {name.split("@")[0] for name in arrays}
    groups = {name: g.name for g in MAP_GROUPS for name in g.fields}
    for f in schema.FIELDS:
        if f.kind != "extras":
            assert groups.get(f.name, f.name) in stored, f.name
    assert {f"{g}_offsets" for g in schema.RAGGED_GROUPS} | {"split_key", "extras_json"} <= stored
    empty = samples_to_arrays([], cfg)
    assert set(empty) == set(arrays)
    for name in arrays:
        # unicode columns are as wide as their longest string: compare the kind only
        assert empty[name].dtype.kind == arrays[name].dtype.kind, name
        if empty[name].dtype.kind != "U":
            assert empty[name].dtype == arrays[name].dtype, name
        assert empty[name].shape[1:] == arrays[name].shape[1:], name
    back = [sample_from_arrays(arrays, i) for i in range(len(got))]
    assert isinstance(back[0].yaw, float) and back[0].yaw == got[0].yaw
    batch = collate_samples(back, dtype=torch.float64)
    for f in schema.fields_of_kind("fixed"):
        assert tuple(getattr(batch, f.name).shape) == (len(got), *schema.resolve_shape(f, cfg))
    assert batch.origin.dtype == batch.yaw.dtype == torch.float64
    width = max(len(s.centerline_points) for s in got)
    assert batch.centerlines.points.shape == (len(got), width, 2)
    assert int(batch.centerlines.mask.sum()) == sum(len(s.centerline_points) for s in got)
