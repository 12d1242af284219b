"""File decoding shared by the readers: one error rule for a file that cannot be decoded.

A file that exists but cannot be decoded as what a reader expects (invalid JSON, a corrupt
parquet or feather file, a map the ``av2`` package rejects) is reported as a
:class:`~ontrack.data.errors.DataFormatError` on the field ``"<file>"``, with the decoder's own
error as the "got" part and as the cause.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ontrack.data.errors import DataFormatError

__all__ = ["check_columns", "decoding", "load_json"]


@contextmanager
def decoding(path: Path, expected: str, errors: tuple[type[Exception], ...]) -> Iterator[None]:
    """Turn the decoder ``errors`` raised in the block into a :class:`DataFormatError`.

    Args:
        path: the file being decoded (named in the message).
        expected: what the file should be, in words (``"a parquet file"``).
        errors: the exception types the decoder raises on a bad file; others propagate.

    Raises:
        DataFormatError: on field ``"<file>"``, got ``"<ErrorType>: <message>"``.
    """
    try:
        yield
    except errors as exc:
        raise DataFormatError(path, "<file>", expected, f"{type(exc).__name__}: {exc}") from exc


def load_json(path: Path) -> Any:
    """Parse a JSON file.

    Raises:
        FileNotFoundError: if the file does not exist.
        DataFormatError: if it is not valid (UTF-8) JSON.
    """
    bad_json = (json.JSONDecodeError, UnicodeDecodeError)
    with decoding(path, "valid JSON", bad_json), path.open("rb") as f:
        return json.load(f)


def check_columns(path: Path, names: Iterable[str], required: Iterable[str]) -> None:
    """Check that a table has the columns a reader needs.

    Args:
        path: the table's file (named in the message).
        names: the column names the file has.
        required: the column names the reader needs, checked in this order.

    Raises:
        DataFormatError: on the first missing column, named as the field.
    """
    present = set(names)
    for col in required:
        if col not in present:
            raise DataFormatError(path, col, "the column to be present", "it missing")
