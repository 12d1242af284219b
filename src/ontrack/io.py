"""Writing results safely: atomic files, JSON of configs and arrays, output directories.

Every file this project writes (caches, checkpoints, evaluations, reports) goes to a temporary
name in the same directory and is moved into place with :func:`os.replace`, so a reader never
sees a half-written file and a killed process leaves the previous version intact. Output
directories are never reused: :func:`fresh_output_dir` refuses a directory that already holds
something, so no command overwrites a user's earlier results.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

__all__ = [
    "OutputExistsError",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "fresh_output_dir",
    "to_jsonable",
]


class OutputExistsError(FileExistsError):
    """An output directory already holds results that a command would overwrite."""


def atomic_write_bytes(path: str | os.PathLike[str], write: Callable[[IO[bytes]], Any]) -> None:
    """Write a file through ``write(f)`` on a temporary file, then move it into place.

    Args:
        path: destination; its directory must exist.
        write: called with the open binary temporary file.
    """
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 text atomically (see :func:`atomic_write_bytes`)."""
    data = text.encode()
    atomic_write_bytes(path, lambda f: f.write(data))


def to_jsonable(value: Any, *, non_finite: Literal["null", "string"] = "null") -> Any:
    """A plain JSON form of results and settings.

    Dataclasses become dicts, tuples lists, numpy scalars and arrays Python numbers and lists,
    paths strings, torch tensors lists. JSON has no NaN or infinity: with ``non_finite="null"``
    they become ``None`` (reads as "not defined": a metric without data); with ``"string"``
    they become ``"nan"`` / ``"inf"`` / ``"-inf"`` (a setting whose value is infinite, such as
    "no cap", keeps its meaning).

    Raises:
        TypeError: for a value of any other type (naming the type).
    """
    if is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(asdict(value), non_finite=non_finite)
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v, non_finite=non_finite) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v, non_finite=non_finite) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), non_finite=non_finite)
    if isinstance(value, np.generic):
        return to_jsonable(value.item(), non_finite=non_finite)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        return None if non_finite == "null" else str(value)
    if value is None or isinstance(value, bool | int | str):
        return value
    if type(value).__module__.startswith("torch"):
        return to_jsonable(value.detach().cpu().numpy(), non_finite=non_finite)
    raise TypeError(f"cannot write a {type(value).__name__} as JSON")


def atomic_write_json(
    path: str | os.PathLike[str],
    value: Any,
    *,
    non_finite: Literal["null", "string"] = "null",
    sort_keys: bool = True,
) -> None:
    """Write ``to_jsonable(value, non_finite=...)`` as indented JSON, atomically."""
    text = json.dumps(to_jsonable(value, non_finite=non_finite), indent=1, sort_keys=sort_keys)
    atomic_write_text(path, text + "\n")


def fresh_output_dir(path: str | os.PathLike[str]) -> Path:
    """Create an output directory that holds nothing yet.

    Args:
        path: the directory; it may exist if it is empty.

    Returns:
        The directory.

    Raises:
        OutputExistsError: if ``path`` exists and is not an empty directory (its content is
            left untouched).
    """
    out = Path(path)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputExistsError(
            f"{out}: already exists and is not empty; choose a new --out (earlier results are "
            "never overwritten)"
        )
    out.mkdir(parents=True, exist_ok=True)
    return out
