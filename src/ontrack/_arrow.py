"""Reading Parquet files and Arrow columns without pyarrow's pandas layers.

:func:`pyarrow.parquet.read_table` goes through ``pyarrow.dataset`` and ``to_numpy`` through
pyarrow's pandas conversion; either imports pandas (~0.4 s), which a command that only reads
its inputs (``ontrack report``, ``ontrack plot``) then pays for nothing. :func:`read_parquet`
and :func:`arrow_numpy` give the same tables and arrays without them.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["arrow_numpy", "read_parquet"]


def read_parquet(path: str | os.PathLike[str], columns: list[str] | None = None) -> Any:
    """One Parquet file as a ``pyarrow.Table`` (all columns, or ``columns`` in that order).

    The table :func:`pyarrow.parquet.read_table` gives for a single file, read through
    :class:`pyarrow.parquet.ParquetFile` (no ``pyarrow.dataset``, so no pandas import).

    Raises:
        OSError / pyarrow.ArrowInvalid: as ``read_table`` does for a missing or damaged file.
    """
    import pyarrow.parquet as pq

    with pq.ParquetFile(path) as file:
        return file.read(columns=columns)


def arrow_numpy(values: Any) -> NDArray[Any]:
    """A numeric or boolean Arrow array (or chunked array) as numpy, without importing pandas.

    The values and dtype ``values.to_numpy(zero_copy_only=False)`` gives (a floating array's
    nulls as NaN), through DLPack and the validity bits instead of pyarrow's pandas conversion
    layer; treat the result as read-only (it may be a view of the Arrow buffers). Other types,
    and integer or boolean arrays with nulls, take ``to_numpy`` itself.
    """
    import pyarrow as pa

    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    kind, count, offset = values.type, len(values), values.offset
    if pa.types.is_boolean(kind) and values.null_count == 0:
        return _bits(values.buffers()[1], offset, count)
    numeric = pa.types.is_integer(kind) or pa.types.is_floating(kind)
    if numeric and values.null_count == 0:
        return np.from_dlpack(values)
    if not pa.types.is_floating(kind):
        return np.asarray(values.to_numpy(zero_copy_only=False))
    validity, data = values.buffers()[:2]
    plain = pa.Array.from_buffers(kind, count, [None, data], offset=offset)
    out = np.array(np.from_dlpack(plain))
    out[~_bits(validity, offset, count)] = np.nan
    return out


def _bits(buffer: Any, offset: int, count: int) -> NDArray[np.bool_]:
    """Entries ``offset .. offset + count`` of an Arrow bitmap (least significant bit first)."""
    if count == 0:
        return np.zeros(0, dtype=bool)
    bits = np.unpackbits(np.frombuffer(buffer, np.uint8), bitorder="little")
    return bits[offset : offset + count].astype(bool)
