"""Compare two output snapshots (``scripts/output_snapshot.sh``) file by file.

    python scripts/compare_outputs.py A B [--added NAME ...]

Files are paired by their path relative to each root. Every file is either ``identical`` (the
same bytes) or compared by its meaning:

- Parquet: the same schema (metadata included) and the same rows in the same order; floating
  columns (also inside lists and structs) equal to an absolute ``1e-12``, NaN equal to NaN, null
  where null; every other column exactly equal.
- JSON: the same structure; numbers equal to ``1e-12``; strings equal once each root's own path
  is replaced by ``<ROOT>``; the values under :data:`VOLATILE_JSON_KEYS` may differ.
- Text (md, csv, tex, txt, yaml, ...): identical after the root replacement, or else every
  number equal to ``1e-12`` with the text between the numbers identical.
- PNG: the same decoded pixels (``matplotlib.image.imread``): the files also hold metadata that
  may change with the matplotlib version.
- NPZ: the same arrays (floating ones to ``1e-12``).
- CSV: as text, after the columns and rows below are left out of B.
- Checkpoints (``.ckpt``) and the command logs (``logs/`` at the top) are skipped, with a note.

``--added NAME`` names a quantity that B's code adds on purpose (a new metric or column): B's
Parquet columns and JSON keys of that name that A lacks, B's CSV columns headed by it and B's
CSV rows holding it as a field are left out before comparing, and the file's detail line says
what was left out; everything both sides have must still agree. A name also matches a field
that ends in ``/NAME`` (``val/NAME`` in a training log).

One line per file (``STATUS path: detail``) and a summary are printed; the exit status is 1 if
any file differs or is on one side only, else 0.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import re
import sys
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

#: Largest absolute difference between two numbers that are taken as equal.
TOLERANCE = 1e-12

#: JSON values that may differ between two snapshots of the same code: dotted key paths from
#: the top of a file (``*`` matches any one key); the keys themselves must still be the same.
#: Found by comparing two snapshots of the same code (the only values that differed); each is a
#: wall-clock measurement, not a result:
#:
#: - ``timing.*``: ``seconds``, ``predict_seconds`` and ``samples_per_second`` of ``ontrack
#:   evaluate`` (``summary.json``, the ``--json`` output);
#: - ``seconds``: the training time in a run's ``metrics.json`` and the time to write a shard in
#:   a prepared cache's ``shard-*.json``.
#:
#: Absolute paths are not volatile keys: each root's path is replaced by ``<ROOT>`` in every
#: string and text file instead (the study writes its own directory into ``study.json``, the
#: run configurations and its evaluations' ``summary.json``), so any other path must agree.
VOLATILE_JSON_KEYS: tuple[str, ...] = ("timing.*", "seconds")

#: Top-level directories that are not compared (the commands' own stdout and stderr).
SKIPPED_DIRECTORIES = ("logs",)

#: File suffixes that are not compared.
SKIPPED_SUFFIXES = {".ckpt": "checkpoint (binary, saved by the training code, not evaluation)"}

TEXT_SUFFIXES = {".md", ".csv", ".tex", ".txt", ".yaml", ".yml", ".svg"}

_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)\b")


@dataclass(frozen=True)
class Outcome:
    """The comparison of one file.

    Attributes:
        status: ``identical`` (same bytes), ``equal`` (by the file kind's rule), ``skipped``
            or ``DIFFERENT`` (also: on one side only).
        detail: why (empty for identical bytes).
    """

    status: str
    detail: str = ""


@dataclass(frozen=True)
class Roots:
    """The two snapshot roots, their replacement in text (``<ROOT>``) and B's added names."""

    a: Path
    b: Path
    added: frozenset[str] = frozenset()

    def is_added(self, name: str) -> bool:
        """Whether ``name`` is one of ``--added`` (or ends in ``/`` and one of them)."""
        return any(name == n or name.endswith("/" + n) for n in self.added)

    def normalise_a(self, text: str) -> str:
        """``text`` of a file of A with A's path (as given and resolved) as ``<ROOT>``."""
        return _replace_root(text, self.a)

    def normalise_b(self, text: str) -> str:
        """``text`` of a file of B with B's path (as given and resolved) as ``<ROOT>``."""
        return _replace_root(text, self.b)


def _replace_root(text: str, root: Path) -> str:
    for spelling in sorted({str(root), str(root.resolve())}, key=len, reverse=True):
        text = text.replace(spelling, "<ROOT>")
    return text


def numbers_equal(x: float, y: float) -> bool:
    """Equal to :data:`TOLERANCE`; NaN equals NaN, infinities equal themselves."""
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) and math.isnan(y)
    if math.isinf(x) or math.isinf(y):
        return x == y
    return abs(x - y) <= TOLERANCE


# --- JSON ------------------------------------------------------------------------------------


def _is_volatile(path: tuple[str, ...]) -> bool:
    """Whether the key path matches one of :data:`VOLATILE_JSON_KEYS` (whole, from the top)."""
    for pattern in VOLATILE_JSON_KEYS:
        parts = pattern.split(".")
        if len(parts) == len(path) and all(p in ("*", k) for p, k in zip(parts, path, strict=True)):
            return True
    return False


def compare_json(
    a: Any,
    b: Any,
    roots: Roots,
    path: tuple[str, ...] = (),
    left_out: set[str] | None = None,
) -> list[str]:
    """The differences between two decoded JSON values, volatile keys left out.

    Args:
        a: the value of A.
        b: the value of B.
        roots: the roots and B's added names.
        path: the key path of ``a`` and ``b`` from the top of the file.
        left_out: collects B's added keys (``--added``) that were left out, when given.

    Returns:
        One ``key.path: what`` line per difference; empty when equal.
    """
    where = ".".join(path) or "(top)"
    if _is_volatile(path):
        return []
    if isinstance(a, dict) and isinstance(b, dict):
        diffs = [f"{where}: key {k!r} only in A" for k in sorted(a.keys() - b.keys())]
        only_b = sorted(b.keys() - a.keys())
        added = {str(k) for k in only_b if roots.is_added(str(k))}
        if left_out is not None:
            left_out |= added
        diffs += [f"{where}: key {k!r} only in B" for k in only_b if str(k) not in added]
        for key in sorted(a.keys() & b.keys()):
            diffs += compare_json(a[key], b[key], roots, (*path, str(key)), left_out)
        return diffs
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} != {len(b)} items"]
        diffs = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            diffs += compare_json(x, y, roots, (*path, str(i)), left_out)
        return diffs
    if _is_number(a) and _is_number(b):
        return [] if numbers_equal(float(a), float(b)) else [f"{where}: {a!r} != {b!r}"]
    if isinstance(a, str) and isinstance(b, str):
        same = roots.normalise_a(a) == roots.normalise_b(b)
        return [] if same else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b and type(a) is type(b) else [f"{where}: {a!r} != {b!r}"]


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def compare_json_files(a: Path, b: Path, roots: Roots) -> Outcome:
    """Two JSON files by :func:`compare_json`."""
    left_out: set[str] = set()
    diffs = compare_json(json.loads(a.read_text()), json.loads(b.read_text()), roots, (), left_out)
    equal = "JSON equal (numbers to 1e-12, volatile keys left out)"
    return _outcome(diffs, equal, sorted(left_out))


# --- text ------------------------------------------------------------------------------------


def compare_text(a: str, b: str) -> list[str]:
    """Numbers to :data:`TOLERANCE`, the text between them identical (``line N: what``)."""
    lines_a, lines_b = a.splitlines(), b.splitlines()
    if len(lines_a) != len(lines_b):
        return [f"{len(lines_a)} != {len(lines_b)} lines"]
    diffs = []
    for number, (x, y) in enumerate(zip(lines_a, lines_b, strict=True), start=1):
        if x == y:
            continue
        words_x, words_y = _NUMBER.split(x), _NUMBER.split(y)
        values_x, values_y = _NUMBER.findall(x), _NUMBER.findall(y)
        same = words_x == words_y and all(
            numbers_equal(float(u), float(v)) for u, v in zip(values_x, values_y, strict=True)
        )
        if not same:
            diffs.append(f"line {number}: {x!r} != {y!r}")
    return diffs


def compare_text_files(a: Path, b: Path, roots: Roots) -> Outcome:
    """Two text files, roots replaced: identical, else by :func:`compare_text`."""
    text_a, text_b = roots.normalise_a(a.read_text()), roots.normalise_b(b.read_text())
    if text_a == text_b:
        return Outcome("equal", "text identical once the roots are replaced")
    return _outcome(compare_text(text_a, text_b), "text equal (numbers to 1e-12)")


def compare_csv_files(a: Path, b: Path, roots: Roots) -> Outcome:
    """Two CSV files as text, B's added columns and rows left out first (module doc)."""
    text_a, text_b = roots.normalise_a(a.read_text()), roots.normalise_b(b.read_text())
    if text_a == text_b:
        return Outcome("equal", "text identical once the roots are replaced")
    rows_a = list(csv.reader(io.StringIO(text_a)))
    rows_b = list(csv.reader(io.StringIO(text_b)))
    header_a = rows_a[0] if rows_a else []
    header_b = rows_b[0] if rows_b else []
    kept = [i for i, name in enumerate(header_b) if name in header_a or not roots.is_added(name)]
    left_out = {header_b[i] for i in range(len(header_b)) if i not in kept}
    body_b = []
    for row in rows_b[1:]:
        names = {field for field in row if roots.is_added(field)}
        if names:
            left_out |= names
            continue
        body_b.append([row[i] for i in kept if i < len(row)])
    diffs = compare_text(_csv_text(rows_a), _csv_text([[header_b[i] for i in kept], *body_b]))
    return _outcome(diffs, "CSV equal (numbers to 1e-12)", sorted(left_out))


def _csv_text(rows: list[list[str]]) -> str:
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return out.getvalue()


# --- arrays ----------------------------------------------------------------------------------


def compare_arrow(a: pa.Array, b: pa.Array, where: str) -> list[str]:
    """Nulls in the same places, floating values to :data:`TOLERANCE`, the rest exactly."""
    if a.type != b.type:
        return [f"{where}: type {a.type} != {b.type}"]
    if len(a) != len(b):
        return [f"{where}: {len(a)} != {len(b)} values"]
    nulls_a = a.is_null().to_numpy(zero_copy_only=False)
    if not np.array_equal(nulls_a, b.is_null().to_numpy(zero_copy_only=False)):
        return [f"{where}: nulls in other places"]
    kind = a.type
    if pa.types.is_list(kind) or pa.types.is_large_list(kind) or pa.types.is_fixed_size_list(kind):
        lengths_a = pc.fill_null(pc.list_value_length(a), 0).to_numpy(zero_copy_only=False)
        lengths_b = pc.fill_null(pc.list_value_length(b), 0).to_numpy(zero_copy_only=False)
        if not np.array_equal(lengths_a, lengths_b):
            return [f"{where}: list lengths differ"]
        return compare_arrow(pc.list_flatten(a), pc.list_flatten(b), f"{where}[]")
    if pa.types.is_struct(kind):
        diffs = []
        for i in range(kind.num_fields):
            name = kind.field(i).name
            diffs += compare_arrow(a.field(i), b.field(i), f"{where}.{name}")
        return diffs
    if pa.types.is_floating(kind):
        return compare_floats(
            a.to_numpy(zero_copy_only=False)[~nulls_a],
            b.to_numpy(zero_copy_only=False)[~nulls_a],
            where,
        )
    if not a.equals(b):
        first = next(i for i in range(len(a)) if a[i] != b[i])
        return [f"{where}: row {first}: {a[first]} != {b[first]}"]
    return []


def compare_floats(a: np.ndarray, b: np.ndarray, where: str) -> list[str]:
    """Equal to :data:`TOLERANCE`, NaN equal to NaN (the first difference is named)."""
    if a.shape != b.shape:
        return [f"{where}: shape {a.shape} != {b.shape}"]
    x, y = a.astype(np.float64), b.astype(np.float64)
    same = (np.isnan(x) & np.isnan(y)) | (x == y) | (np.abs(x - y) <= TOLERANCE)
    if same.all():
        return []
    first = np.unravel_index(int(np.argmin(same)), same.shape)
    return [
        f"{where}: {int((~same).sum())} values differ, first at {tuple(map(int, first))}: "
        f"{float(x[first])!r} != {float(y[first])!r}"
    ]


def compare_parquet_files(a: Path, b: Path, roots: Roots) -> Outcome:
    """Two Parquet files: the same schema (metadata included), rows by :func:`compare_arrow`."""
    # parquet outputs hold no absolute paths: only the added names are used
    table_a, table_b = pq.read_table(a), pq.read_table(b)
    left_out = [
        n for n in table_b.column_names if n not in table_a.schema.names and roots.is_added(n)
    ]
    table_b = table_b.drop_columns(left_out)
    if not table_a.schema.equals(table_b.schema, check_metadata=True):
        return Outcome("DIFFERENT", f"schema: {table_a.schema} != {table_b.schema}")
    if table_a.num_rows != table_b.num_rows:
        return Outcome("DIFFERENT", f"{table_a.num_rows} != {table_b.num_rows} rows")
    diffs = []
    for name in table_a.column_names:
        column_a = table_a.column(name).combine_chunks()
        column_b = table_b.column(name).combine_chunks()
        diffs += compare_arrow(column_a, column_b, name)
    return _outcome(diffs, f"parquet equal ({table_a.num_rows} rows, floats to 1e-12)", left_out)


def compare_npz_files(a: Path, b: Path, roots: Roots) -> Outcome:
    """Two ``.npz`` archives: the same array names and dtypes, values as in the module doc."""
    del roots
    with np.load(a, allow_pickle=False) as arrays_a, np.load(b, allow_pickle=False) as arrays_b:
        if sorted(arrays_a.files) != sorted(arrays_b.files):
            return Outcome("DIFFERENT", f"arrays {arrays_a.files} != {arrays_b.files}")
        diffs = []
        for name in sorted(arrays_a.files):
            x, y = arrays_a[name], arrays_b[name]
            if x.dtype != y.dtype:
                diffs.append(f"{name}: dtype {x.dtype} != {y.dtype}")
            elif np.issubdtype(x.dtype, np.floating):
                diffs += compare_floats(x, y, name)
            elif not np.array_equal(x, y):
                diffs.append(f"{name}: values differ")
    return _outcome(diffs, "arrays equal (floats to 1e-12)")


def compare_png_files(a: Path, b: Path, roots: Roots) -> Outcome:
    """Two PNG images: the same size and the same decoded pixel values."""
    del roots
    from matplotlib import image

    pixels_a, pixels_b = image.imread(a), image.imread(b)
    if pixels_a.shape != pixels_b.shape:
        return Outcome("DIFFERENT", f"image size {pixels_a.shape} != {pixels_b.shape}")
    if not np.array_equal(pixels_a, pixels_b):
        changed = int(np.any(pixels_a != pixels_b, axis=-1).sum())
        return Outcome("DIFFERENT", f"{changed} pixels differ")
    return Outcome("equal", f"same pixels ({pixels_a.shape[1]}x{pixels_a.shape[0]})")


def _outcome(diffs: list[str], equal: str, left_out: list[str] | None = None) -> Outcome:
    if not diffs:
        added = f"; B's added {', '.join(left_out)} left out" if left_out else ""
        return Outcome("equal", equal + added)
    shown = "; ".join(diffs[:5])
    more = f" (and {len(diffs) - 5} more)" if len(diffs) > 5 else ""
    return Outcome("DIFFERENT", shown + more)


# --- files -----------------------------------------------------------------------------------

Comparer = Callable[[Path, Path, Roots], Outcome]

COMPARERS: dict[str, Comparer] = {
    ".parquet": compare_parquet_files,
    ".json": compare_json_files,
    ".npz": compare_npz_files,
    ".png": compare_png_files,
    **dict.fromkeys(TEXT_SUFFIXES, compare_text_files),
    ".csv": compare_csv_files,
}


def skip_reason(relative: Path) -> str | None:
    """Why a file is not compared, or None."""
    if relative.parts[0] in SKIPPED_DIRECTORIES:
        return "command log (stdout and stderr, with timings)"
    return SKIPPED_SUFFIXES.get(relative.suffix)


def compare_file(a: Path, b: Path, roots: Roots) -> Outcome:
    """One pair of files: identical bytes, else compared by their suffix's rules."""
    if a.read_bytes() == b.read_bytes():
        return Outcome("identical")
    comparer = COMPARERS.get(a.suffix.lower())
    if comparer is None:
        return Outcome("DIFFERENT", "bytes differ (no rule for this kind of file)")
    try:
        return comparer(a, b, roots)
    except (OSError, ValueError, UnicodeDecodeError, pa.ArrowException, zipfile.BadZipFile) as exc:
        return Outcome("DIFFERENT", f"cannot compare: {type(exc).__name__}: {exc}")


def files_under(root: Path) -> set[Path]:
    """Every regular file under ``root``, relative to it."""
    return {p.relative_to(root) for p in root.rglob("*") if p.is_file()}


def compare_trees(
    a: Path, b: Path, added: frozenset[str] = frozenset()
) -> Iterator[tuple[Path, Outcome]]:
    """Every file of either tree, sorted by path, with its outcome (``added``: module doc)."""
    roots = Roots(a, b, added)
    files_a, files_b = files_under(a), files_under(b)
    for relative in sorted(files_a | files_b):
        reason = skip_reason(relative)
        if reason is not None:
            yield relative, Outcome("skipped", reason)
        elif relative not in files_b:
            yield relative, Outcome("DIFFERENT", "only in A")
        elif relative not in files_a:
            yield relative, Outcome("DIFFERENT", "only in B")
        else:
            yield relative, compare_file(a / relative, b / relative, roots)


def main(argv: list[str] | None = None) -> int:
    """The command: compare two snapshot trees; 1 if anything differs, else 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="the reference snapshot")
    parser.add_argument("b", type=Path, help="the snapshot compared with it")
    parser.add_argument(
        "--added",
        action="append",
        default=[],
        metavar="NAME",
        help="a column or key that B adds on purpose (repeatable; module doc)",
    )
    args = parser.parse_args(argv)
    for root in (args.a, args.b):
        if not root.is_dir():
            parser.error(f"{root}: not a directory")
    counts: dict[str, int] = {}
    for relative, outcome in compare_trees(args.a, args.b, frozenset(args.added)):
        counts[outcome.status] = counts.get(outcome.status, 0) + 1
        detail = f": {outcome.detail}" if outcome.detail else ""
        print(f"{outcome.status:<9} {relative}{detail}")
    summary = ", ".join(f"{n} {status}" for status, n in sorted(counts.items()))
    different = counts.get("DIFFERENT", 0)
    verdict = "DIFFERENT" if different else "ALL EQUAL"
    print(f"{verdict}: {summary} ({args.a} vs {args.b})")
    return 1 if different else 0


if __name__ == "__main__":
    sys.exit(main())
