"""ScenarioNet pickles: safe unpickling and the field checks of the raw scenario dict.

Security note: pickles can execute code when loaded. By default the files are unpickled with an
allow-list (plain Python containers and numpy arrays only) and anything else is reported as a
:class:`~ontrack.data.errors.DataFormatError`; pass ``trusted=True`` to lift it.

The field checks (:func:`field_of`, :func:`float_array`, :func:`per_step_array`) raise a
:class:`~ontrack.data.errors.DataFormatError` naming the file and the dotted field path.
"""

from __future__ import annotations

import io
import os
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ontrack.data.errors import DataFormatError
from ontrack.data.scene import FloatArray

__all__ = ["field_of", "float_array", "load_pickle", "load_scenarionet_pickle", "per_step_array"]

# Allow-list for the safe unpickler: everything the converters are known to emit.
_SAFE_GLOBALS = frozenset(
    {
        ("builtins", n)
        for n in (
            "dict",
            "list",
            "tuple",
            "set",
            "frozenset",
            "int",
            "float",
            "complex",
            "str",
            "bytes",
            "bytearray",
            "bool",
            "slice",
            "range",
        )
    }
    | {("collections", n) for n in ("defaultdict", "OrderedDict", "Counter", "deque")}
    | {
        (m, n)
        for m in ("numpy.core.multiarray", "numpy._core.multiarray")
        for n in ("_reconstruct", "scalar")
    }
    | {(m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")}
    | {("numpy", "ndarray"), ("numpy", "dtype")}
)


class _SafeUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, path: Path) -> None:
        super().__init__(file)
        self._path = path

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in _SAFE_GLOBALS:
            raise DataFormatError(
                self._path,
                "<file>",
                "only plain containers and numpy arrays (pass trusted=True to allow more)",
                f"a pickled object of class {module}.{name}",
            )
        return super().find_class(module, name)


def load_pickle(path: Path, trusted: bool) -> Any:
    """Unpickle ``path`` (with the allow-list unless ``trusted``).

    Raises:
        FileNotFoundError: if the file does not exist.
        DataFormatError: a class outside the allow-list, or a truncated/corrupt file.
    """
    try:
        with path.open("rb") as f:
            if trusted:
                return pickle.load(f)
            return _SafeUnpickler(f, path).load()
    except DataFormatError:
        raise
    except FileNotFoundError:
        raise
    except Exception as exc:  # truncated, corrupt, or not a pickle at all
        raise DataFormatError(
            path, "<file>", "a readable pickle", f"{type(exc).__name__}: {exc}"
        ) from exc


def load_scenarionet_pickle(path: str | os.PathLike[str], trusted: bool = False) -> dict[str, Any]:
    """Unpickle one ScenarioNet scenario file (no conversion).

    Args:
        path: the ``.pkl`` file.
        trusted: unpickle without the allow-list (see module docs).

    Returns:
        The raw scenario dict.

    Raises:
        FileNotFoundError: if the file does not exist.
        DataFormatError: if the file is truncated/corrupt, or is not a dict.
    """
    p = Path(path)
    raw = load_pickle(p, trusted)
    if not isinstance(raw, dict):
        raise DataFormatError(p, "<root>", "a dict", type(raw).__name__)
    return raw


def field_of(d: Mapping[str, Any], key: str, path: Path, where: str) -> Any:
    """``d[key]``, where ``d`` is the field ``where`` of ``path``.

    Raises:
        DataFormatError: ``d`` is not a dict (field ``where``) or has no ``key``
            (field ``where.key``).
    """
    if not isinstance(d, Mapping):
        raise DataFormatError(path, where, "a dict", type(d).__name__)
    if key not in d:
        name = f"{where}.{key}" if where else key
        raise DataFormatError(path, name, "the key to be present", "it missing")
    return d[key]


def float_array(
    value: Any, path: Path, name: str, shapes: Sequence[tuple[int | None, ...]]
) -> FloatArray:
    """``value`` as a float64 array of one of ``shapes`` (None = any size on that axis).

    Raises:
        DataFormatError: not numeric, or of another shape (field ``name``).
    """
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataFormatError(path, name, "a numeric array", f"{type(value).__name__}") from exc
    got = a.shape
    for shape in shapes:
        if len(shape) == len(got):
            for s, n in zip(shape, got, strict=True):
                if s is not None and s != n:
                    break
            else:
                return a
    want = " or ".join(str(tuple("N" if s is None else s for s in sh)) for sh in shapes)
    raise DataFormatError(path, name, f"shape {want}", f"shape {a.shape}")


def per_step_array(value: Any, path: Path, name: str, length: int) -> FloatArray:
    """``value`` as ``(length,)`` float64 (``(length, 1)`` is accepted and flattened)."""
    a = float_array(value, path, name, [(length,), (length, 1)])
    return a.reshape(length)
