"""Atomic writes, JSON of results, and output directories that are never reused."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from ontrack.io import (
    OutputExistsError,
    atomic_write_bytes,
    atomic_write_json,
    fresh_output_dir,
    to_jsonable,
)


@dataclass
class _Settings:
    name: str
    values: tuple[float, ...]


def test_to_jsonable_types() -> None:
    value = {
        "settings": _Settings("a", (1.0, math.nan)),
        "array": np.arange(3, dtype=np.int64),
        "scalar": np.float32(0.5),
        "path": Path("/x/y"),
        "tensor": torch.tensor([1.5, math.inf]),
    }
    assert to_jsonable(value) == {
        "settings": {"name": "a", "values": [1.0, None]},
        "array": [0, 1, 2],
        "scalar": 0.5,
        "path": "/x/y",
        "tensor": [1.5, None],
    }
    with pytest.raises(TypeError, match="cannot write a object as JSON"):
        to_jsonable(object())


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"
    atomic_write_json(target, {"a": 1})

    def explode(f: object) -> None:
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write_bytes(target, explode)
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


def test_fresh_output_dir_refuses_results(tmp_path: Path) -> None:
    out = fresh_output_dir(tmp_path / "eval" / "run1")
    assert out.is_dir()
    assert fresh_output_dir(out) == out  # empty: fine
    (out / "per_sample.parquet").write_bytes(b"results")
    with pytest.raises(OutputExistsError, match="already exists and is not empty"):
        fresh_output_dir(out)
    assert (out / "per_sample.parquet").read_bytes() == b"results"
