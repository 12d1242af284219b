"""Reading the JSON objects of an evaluation's files: each field checked, errors naming its key.

A :class:`JsonObject` is one object of a parsed file with its place (the file, the dotted key);
its readers check a field's JSON type and return it unchanged (an integer stays an integer, so
that what is read writes back the same), and raise :class:`EvaluationFormatError` naming the
file and the key of a missing or mistyped field.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from ontrack.formats.intervals import Interval

__all__ = [
    "ABSENT",
    "EvaluationFormatError",
    "JsonObject",
    "interval_dicts",
    "is_int",
    "is_number",
    "read_interval",
]

_T = TypeVar("_T")
ABSENT = object()


class EvaluationFormatError(ValueError):
    """An evaluation directory's file does not follow :mod:`ontrack.formats.evaluation.files`."""


class JsonObject:
    """One JSON object of the file being read, with its place for messages.

    Args:
        value: the parsed JSON value (must be an object).
        file: the file, as messages name it.
        key: the dotted key of ``value`` in the file (``""`` for the whole file).
    """

    def __init__(self, value: Any, file: str, key: str = "") -> None:
        self.file, self.key = file, key
        if not isinstance(value, dict):
            raise self.error("", "an object", value)
        self.value: dict[str, Any] = value

    def error(self, name: str, expected: str, got: Any) -> EvaluationFormatError:
        """The error for field ``name`` of this object (``""``: the object itself)."""
        key = ".".join(k for k in (self.key, name) if k)
        if not key:
            return EvaluationFormatError(f"{self.file}: expected a JSON object, got {got!r:.60}")
        return EvaluationFormatError(
            f"{self.file}: field {key!r}: expected {expected}, got {got!r:.60}"
        )

    def raw(self, name: str, *, optional: bool = False) -> Any:
        """The value of ``name`` (:data:`ABSENT` for a missing ``optional`` field)."""
        if name in self.value:
            return self.value[name]
        if optional:
            return ABSENT
        key = ".".join(k for k in (self.key, name) if k)
        raise EvaluationFormatError(f"{self.file}: field {key!r} is missing")

    def child(self, name: str) -> JsonObject:
        """The object under ``name``."""
        return JsonObject(self.raw(name), self.file, ".".join(k for k in (self.key, name) if k))

    def checked(self, name: str, ok: Callable[[Any], bool], expected: str) -> Any:
        """The value of ``name`` if ``ok(value)``, else the error saying ``expected``."""
        value = self.raw(name)
        if not ok(value):
            raise self.error(name, expected, value)
        return value

    def integer(self, name: str) -> int:
        value: int = self.checked(name, is_int, "an integer")
        return value

    def text(self, name: str) -> str:
        value: str = self.checked(name, lambda v: isinstance(v, str), "a string")
        return value

    def optional_text(self, name: str) -> str | None:
        value: str | None = self.checked(
            name, lambda v: v is None or isinstance(v, str), "a string or null"
        )
        return value

    def flag(self, name: str) -> bool:
        value: bool = self.checked(name, lambda v: isinstance(v, bool), "true or false")
        return value

    def number(self, name: str) -> float:
        """A number as it is written (an integer stays one); ``null`` (NaN's form) reads as NaN."""
        value: float | None = self.optional_number(name)
        return math.nan if value is None else value

    def optional_number(self, name: str) -> float | None:
        value: float | None = self.checked(
            name, lambda v: v is None or is_number(v), "a number or null"
        )
        return value

    def mapping(self, name: str, value_ok: Callable[[Any], bool], expected: str) -> dict[str, Any]:
        """An object whose every value passes ``value_ok`` (``expected`` says what it is)."""
        value = self.checked(
            name,
            lambda v: isinstance(v, dict) and all(value_ok(x) for x in v.values()),
            f"an object of {expected}",
        )
        return dict(value)

    def each(self, name: str, read: Callable[[JsonObject], _T]) -> dict[str, _T]:
        """An object of objects, each read with ``read``."""
        block = self.child(name)
        return {k: read(block.child(k)) for k in block.value}

    def strings(self, name: str) -> tuple[str, ...]:
        value = self.checked(
            name,
            lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
            "a list of strings",
        )
        return tuple(value)


def is_int(value: Any) -> bool:
    """A JSON integer (not a boolean)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A JSON number (not a boolean)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def read_interval(block: JsonObject) -> Interval:
    """An :class:`Interval`; ``confidence`` may be left out (the record's default)."""
    given = block.raw("confidence", optional=True)
    return Interval(
        estimate=block.number("estimate"),
        low=block.number("low"),
        high=block.number("high"),
        count=block.integer("count"),
        **({} if given is ABSENT else {"confidence": block.number("confidence")}),
    )


def interval_dicts(values: Mapping[str, Interval]) -> dict[str, dict[str, Any]]:
    """Name -> :meth:`Interval.to_dict`, in order."""
    return {name: iv.to_dict() for name, iv in values.items()}
