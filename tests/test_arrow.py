"""Parquet and Arrow reading without pandas: the same tables and arrays as pyarrow's own calls.

Expected values come from pyarrow itself (``pq.read_table``, ``to_numpy(zero_copy_only=False)``),
the conversions this module stands in for.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ontrack._arrow import arrow_numpy, read_parquet
from tests.evaluation_files import write_evaluation


def _same(got: np.ndarray, expected: np.ndarray) -> None:
    assert got.dtype == expected.dtype and got.shape == expected.shape
    np.testing.assert_array_equal(got, expected)  # (NaN equals NaN here)


@settings(max_examples=60, deadline=None)
@given(
    values=st.lists(st.floats(width=32), max_size=40),
    nulls=st.lists(st.booleans(), max_size=40),
    start=st.integers(0, 5),
    kind=st.sampled_from([pa.float64(), pa.float32(), pa.int64(), pa.int32(), pa.bool_()]),
    chunks=st.integers(1, 3),
)
def test_arrays_convert_as_to_numpy_does(
    values: list[float], nulls: list[bool], start: int, kind: pa.DataType, chunks: int
) -> None:
    mask = [nulls[i % len(nulls)] if nulls else False for i in range(len(values))]
    if pa.types.is_boolean(kind):
        raw: list[object] = [v > 0 for v in values]
    elif pa.types.is_integer(kind):
        raw = [int(v) % 1000 if np.isfinite(v) else -1 for v in values]
    else:
        raw = list(values)
    array = pa.array([None if m else v for v, m in zip(raw, mask, strict=True)], kind)
    sliced = array.slice(min(start, len(array)))  # a non-zero offset into the buffers
    parts = np.array_split(np.arange(len(sliced)), chunks)
    chunked = pa.chunked_array([sliced.slice(p[0], len(p)) for p in parts if len(p)], kind)
    for value in (sliced, chunked):
        _same(arrow_numpy(value), value.to_numpy(zero_copy_only=False))


def test_list_columns_and_computed_arrays_convert_as_to_numpy_does() -> None:
    lists = pa.array([[1.5, None, 2.0], None, [], [3.0]], pa.large_list(pa.float64()))
    flat = pc.list_flatten(lists)
    for value in (flat, flat.is_null(), lists.offsets, lists.is_null()):
        _same(arrow_numpy(value), value.to_numpy(zero_copy_only=False))
    strings = pa.array(["a", None])  # not numeric: pyarrow's own conversion
    assert list(arrow_numpy(strings)) == ["a", None]


def test_read_parquet_gives_read_table_s_table(tmp_path: Path) -> None:
    table = pa.table(
        {"id": ["x", "y", None], "v": [1.0, None, 3.0], "l": [[1], [], None]},
        metadata={b"k": b"v"},
    )
    pq.write_table(table, tmp_path / "t.parquet", row_group_size=2)
    assert read_parquet(tmp_path / "t.parquet").equals(pq.read_table(tmp_path / "t.parquet"))
    assert read_parquet(tmp_path / "t.parquet").schema.metadata == {b"k": b"v"}
    picked = read_parquet(tmp_path / "t.parquet", ["v", "id"])
    assert picked.equals(pq.read_table(tmp_path / "t.parquet", columns=["v", "id"]))
    with pytest.raises((OSError, pa.ArrowInvalid)):
        read_parquet(tmp_path / "missing.parquet")


def test_reading_an_evaluation_imports_no_pandas(tmp_path: Path) -> None:
    """``ontrack report`` and ``ontrack plot`` read evaluations without loading pandas."""
    ids = ["s/1@3", "s/2@3"]
    path = write_evaluation(tmp_path / "ev", ids, {"offroad": [0.5, float("nan")]})
    script = textwrap.dedent(
        f"""
        import sys
        from ontrack.formats.evaluation.reading import load_evaluation
        e = load_evaluation({str(path)!r})
        assert e.metrics["offroad"][0] == 0.5 and e.metrics["offroad"][1] != 0.5
        print("pandas" in sys.modules)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "False"
