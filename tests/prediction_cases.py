"""Shared pieces of the prediction-file tests: real samples read once, files scored by the CLI.

The source is read once per test module (:func:`source_read_once`): ``evaluate --predictions``
reads it on every call, which would make each case cost a second or more; the predictions file
is still read, checked, matched and scored by the real command every time.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ontrack.cli import main


@contextmanager
def source_read_once() -> Iterator[None]:
    """Within the block, ``load_samples`` returns the same samples for the same arguments."""
    import ontrack.data.sources as sources

    real: Callable[..., Any] = sources.load_samples
    memo: dict[str, Any] = {}

    def load_samples(*args: Any, **kwargs: Any) -> Any:
        key = repr((args, sorted(kwargs.items())))
        if key not in memo:
            memo[key] = real(*args, **kwargs)
        return memo[key]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sources, "load_samples", load_samples)
        yield


def write(table: pa.Table, path: Path) -> Path:
    pq.write_table(table, path)
    return path


def evaluate(
    path: Path, data: str, out: Path, limit: int, *extra: str
) -> tuple[int, dict[str, Any] | None, str]:
    """``ontrack evaluate --predictions PATH ... --json``: exit code, summary (exit 0), stderr.

    Any exception escaping the command fails the calling test (a traceback for the user).
    """
    capture = _Capture()
    with capture:
        code = main(
            ["evaluate", "--predictions", str(path), "--data", data, "--out", str(out),
             "--limit", str(limit), "--json", *extra]
        )  # fmt: skip
    summary = json.loads(capture.out) if code == 0 else None
    return code, summary, capture.err


class _Capture:
    """Collect stdout and stderr of an in-process command (no pytest fixture needed)."""

    def __enter__(self) -> None:
        import contextlib
        import io

        self._out, self._err = io.StringIO(), io.StringIO()
        self._stack = contextlib.ExitStack()
        self._stack.enter_context(contextlib.redirect_stdout(self._out))
        self._stack.enter_context(contextlib.redirect_stderr(self._err))

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
        self.out, self.err = self._out.getvalue(), self._err.getvalue()


def float_bits(table: pa.Table) -> dict[str, bytes]:
    """Every column's values as bytes (floats bit for bit, NaN included), by column name."""
    bits: dict[str, bytes] = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            bits[name + ".offsets"] = np.asarray(col.offsets).tobytes()
            col = col.flatten()
        if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
            bits[name] = col.to_numpy(zero_copy_only=False).tobytes()
        else:
            bits[name] = json.dumps(col.to_pylist()).encode()
    return bits
