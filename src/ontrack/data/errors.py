"""Errors raised by the dataset readers.

Every reader reports malformed input with a :class:`DataFormatError` that names the file and the
field that was wrong, so that a bad file among thousands can be found and fixed (or skipped and
counted) without a debugger.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

__all__ = ["DataFormatError"]


class DataFormatError(ValueError):
    """A data file does not have the structure a reader expects.

    The message always reads ``"<file>: field '<field>': expected <expected>, got <got>"``.

    Attributes:
        path: the offending file (as given by the reader).
        field: the field, key, column or element that was wrong, e.g. ``"tracks"``,
            ``"tracks['ego'].state.position"`` or ``"position_x"``; ``"<file>"`` when the file as a
            whole could not be decoded.
        expected: what the reader expected, in words.
        got: what it found, in words.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        field: str,
        expected: str,
        got: str,
    ) -> None:
        self.path = Path(path)
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{self.path}: field '{field}': expected {expected}, got {got}")

    def __reduce__(self) -> tuple[type[DataFormatError], tuple[str, str, str, str]]:
        """Support pickling (e.g. across DataLoader worker processes)."""
        return (DataFormatError, (str(self.path), self.field, self.expected, self.got))
