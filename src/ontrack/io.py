"""Writing results safely: atomic files, JSON of configs and arrays, output directories.

Every file this project writes (caches, checkpoints, evaluations, reports) goes to a temporary
name in the same directory and is moved into place with :func:`os.replace`, so a reader never
sees a half-written file and a killed process leaves the previous version intact.

Outputs are *claimed* before any work, one way for all of them (the output-claim rule):

- :class:`OutputLock`: an exclusive ``flock`` on a lock file next to (or inside) the output,
  taken without waiting. Of two processes, one gets it and the other a clear
  :class:`OutputBusyError`; the operating system releases it when its holder dies, so a killed
  command never blocks a later one.
- :func:`claim_output_dir`: an evaluation (or any result directory) goes into a directory that
  is absent or empty when claimed; its lock file :data:`LOCK_FILE` stays inside while it is
  written and is removed last, after a success. On an error (or Ctrl-C) what was written is
  removed again, so no half-written directory is left where a later command trusts it; a
  directory whose writer was killed keeps its lock file, and :func:`check_complete` tells a
  reader so.
- :func:`claim_output_file`: a single file (a report, a figure) is published with an exclusive
  hard link, never over an existing file.

No command overwrites a user's earlier results: a claimed directory must be empty, a claimed
file must not exist.
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

__all__ = [
    "LOCK_FILE",
    "IncompleteOutputError",
    "OutputBusyError",
    "OutputExistsError",
    "OutputLock",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_complete",
    "claim_output_dir",
    "claim_output_file",
    "fresh_output_dir",
    "lock_state",
    "remove_stale_temporaries",
    "to_jsonable",
]

#: The lock file inside a claimed output directory while it is being written.
LOCK_FILE = ".ontrack.lock"

LockState = Literal["absent", "held", "stale"]


class OutputExistsError(FileExistsError):
    """An output already holds results that a command would overwrite."""


class OutputBusyError(OutputExistsError):
    """Another process holds the claim on an output (its pid and command in the message)."""


class IncompleteOutputError(OutputExistsError):
    """An output whose writer is still running or was killed before it finished."""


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


def _temporary_owner(name: str) -> int | None:
    """The pid in the name of an :func:`atomic_write_bytes` temporary (``.<name>.tmp-<pid>``)."""
    head, sep, pid = name.rpartition(".tmp-")
    if not sep or not head.startswith(".") or not pid.isdigit():
        return None
    return int(pid)


def remove_stale_temporaries(directory: str | os.PathLike[str], *, recursive: bool = True) -> int:
    """Remove the temporaries of :func:`atomic_write_bytes` whose writer no longer runs.

    A writer killed while it wrote (SIGKILL, power loss) leaves its ``.<name>.tmp-<pid>``; no
    reader ever trusts one (the real name is only ever replaced whole), but they pile up. Call
    this while holding the claim on ``directory``: a temporary of a live process on this host
    is left alone.

    Returns:
        How many were removed.
    """
    removed = 0
    root = Path(directory)
    if not root.is_dir():
        return 0
    for path in root.rglob(".*.tmp-*") if recursive else root.glob(".*.tmp-*"):
        pid = _temporary_owner(path.name)
        if pid is None or pid == os.getpid() or not path.is_file():
            continue
        try:
            os.kill(pid, 0)
            continue  # alive: still writing
        except ProcessLookupError:
            pass
        except PermissionError:
            continue  # alive, another user's
        path.unlink(missing_ok=True)
        removed += 1
    return removed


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


def _describe_holder(lock_path: Path) -> str:
    try:
        text = lock_path.read_text(errors="replace").strip()
    except OSError:
        return "another process"
    return text.splitlines()[0] if text else "another process"


class OutputLock:
    """An exclusive claim on one output: a non-blocking ``flock`` on ``lock_path``.

    Advisory (every ontrack writer takes it before writing), released by the operating system
    when the holder exits or is killed. The lock file records the holder (pid, host, start time,
    command) for the messages of those who do not get it.

    Attributes:
        lock_path: the lock file.
    """

    def __init__(self, lock_path: Path, fd: int) -> None:
        self.lock_path = lock_path
        self._fd: int | None = fd

    @classmethod
    def acquire(
        cls, lock_path: str | os.PathLike[str], what: str, *, wait: bool = False
    ) -> OutputLock:
        """Take the claim now or fail (or, with ``wait``, once its holder lets it go).

        Args:
            lock_path: the lock file (created if absent; its directory must exist).
            what: the output, as the messages name it (``"--out runs/eval1"``).
            wait: block until the holder releases the claim (or exits), saying so once on
                standard error, instead of failing.

        Raises:
            OutputBusyError: another process holds the claim (names it); not with ``wait``.
        """
        path = Path(lock_path)
        for _ in range(100):
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise
                if not wait:
                    os.close(fd)
                    raise OutputBusyError(
                        f"{what}: being written by {_describe_holder(path)}; wait for it to "
                        "finish or choose another output"
                    ) from None
                print(f"{what}: waiting for {_describe_holder(path)}", file=sys.stderr)
                fcntl.flock(fd, fcntl.LOCK_EX)
            # The holder before us may have removed the file after we opened it: the lock is
            # ours only if the path still names the locked file.
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                holder = (
                    f"pid {os.getpid()} on {socket.gethostname()} since "
                    f"{time.strftime('%Y-%m-%d %H:%M:%S')} ({' '.join(sys.argv[:4])})\n"
                )
                os.ftruncate(fd, 0)
                os.write(fd, holder.encode())
                return cls(path, fd)
            os.close(fd)
        raise OutputBusyError(f"{what}: could not take {path}")  # pragma: no cover

    def release(self, *, remove: bool) -> None:
        """Give the claim up; ``remove`` deletes the lock file first (the output is complete)."""
        if self._fd is None:
            return
        if remove:
            self.lock_path.unlink(missing_ok=True)
        os.close(self._fd)  # closing the descriptor releases the flock
        self._fd = None


def lock_state(lock_path: str | os.PathLike[str]) -> LockState:
    """``absent``: no lock file; ``held``: a live process holds it; ``stale``: its holder died."""
    path = Path(lock_path)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return "absent"
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return "held"
    finally:
        os.close(fd)
    return "stale"


def check_complete(directory: str | os.PathLike[str]) -> None:
    """Raise unless ``directory`` was written to the end (no :data:`LOCK_FILE` left in it).

    Raises:
        IncompleteOutputError: its writer still runs, or was killed before it finished (both
            named in the message).
    """
    lock = Path(directory) / LOCK_FILE
    state = lock_state(lock)
    if state == "held":
        raise IncompleteOutputError(
            f"{directory}: still being written by {_describe_holder(lock)}; wait for it"
        )
    if state == "stale":
        raise IncompleteOutputError(
            f"{directory}: incomplete, its writer ({_describe_holder(lock)}) stopped before "
            "it finished; run the command again with a new output"
        )


def _claim_error(out: Path, lock: Path) -> OutputExistsError:
    state = lock_state(lock)
    if state == "held":
        return OutputBusyError(
            f"{out}: being written by {_describe_holder(lock)}; wait for it to finish or "
            "choose another output"
        )
    if state == "stale":
        return IncompleteOutputError(
            f"{out}: holds the incomplete output of a process that stopped before it finished "
            f"({_describe_holder(lock)}); choose a new --out (it is never overwritten)"
        )
    return OutputExistsError(
        f"{out}: already exists and is not empty; choose a new --out (earlier results are "
        "never overwritten)"
    )


@contextmanager
def claim_output_dir(path: str | os.PathLike[str], *, what: str | None = None) -> Iterator[Path]:
    """Claim an output directory for this process, write into it, and release it.

    The directory must be absent or empty. While the ``with`` block runs it holds
    :data:`LOCK_FILE` (locked by :class:`OutputLock`); the lock file is removed when the block
    ends normally. When the block raises (Ctrl-C included), everything written into the
    directory is removed again, and the directory too if this call created it.

    Args:
        path: the output directory (parents are created).
        what: how messages name it (default: the path).

    Yields:
        The directory.

    Raises:
        OutputExistsError: it is a file or holds anything (earlier results; an incomplete
            output is an :class:`IncompleteOutputError`), or its parent is not a directory.
        OutputBusyError: another process holds the claim.
    """
    out = Path(path)
    label = what or str(out)
    lock_path = out / LOCK_FILE
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{label}: is a file, not a directory; choose a new --out")
    if out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir()):
        raise _claim_error(out, lock_path)
    try:
        out.mkdir(parents=True)
        created = True
    except FileExistsError:
        created = False
    except (NotADirectoryError, PermissionError) as exc:
        raise OutputExistsError(f"{label}: cannot create the directory ({exc})") from None
    try:
        lock = OutputLock.acquire(lock_path, label)
    except PermissionError as exc:
        raise OutputExistsError(f"{label}: cannot write there ({exc})") from None
    if any(p.name != LOCK_FILE for p in out.iterdir()):
        lock.release(remove=False)
        raise _claim_error(out, lock_path)
    try:
        yield out
    except BaseException:
        for item in out.iterdir():
            if item.name == LOCK_FILE:
                continue
            if item.is_dir() and not item.is_symlink():
                shutil.rmtree(item, ignore_errors=True)
            else:
                item.unlink(missing_ok=True)
        lock.release(remove=True)
        if created:
            with suppress(OSError):  # something appeared meanwhile: leave it
                out.rmdir()
        raise
    lock.release(remove=True)


@contextmanager
def claim_output_file(
    path: str | os.PathLike[str], *, what: str | None = None
) -> Iterator[Callable[[Callable[[IO[bytes]], Any]], None]]:
    """Claim a single output file, then publish it once, never over an existing file.

    The claim is an :class:`OutputLock` on ``.<name>.lock`` next to the file, held for the
    ``with`` block; the block gets ``publish(write)``, which writes through a temporary file
    (see :func:`atomic_write_bytes`) and links it to ``path`` exclusively.

    Args:
        path: the output file (parents are created).
        what: how messages name it (default: the path).

    Raises:
        OutputExistsError: the file exists (checked when claiming and again when publishing).
        OutputBusyError: another process holds the claim.
    """
    target = Path(path)
    label = what or str(target)

    def exists_error() -> OutputExistsError:
        return OutputExistsError(f"{label}: already exists; choose a new file (never overwritten)")

    if target.exists() or target.is_symlink():
        raise exists_error()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError, PermissionError) as exc:
        raise OutputExistsError(f"{label}: cannot create its directory ({exc})") from None
    try:
        lock = OutputLock.acquire(target.with_name(f".{target.name}.lock"), label)
    except PermissionError as exc:
        raise OutputExistsError(f"{label}: cannot write there ({exc})") from None
    try:
        if target.exists():
            raise exists_error()

        def publish(write: Callable[[IO[bytes]], Any]) -> None:
            staged = target.with_name(f".{target.name}.staged-{os.getpid()}")
            atomic_write_bytes(staged, write)
            try:
                os.link(staged, target)
            except FileExistsError:
                raise exists_error() from None
            finally:
                staged.unlink(missing_ok=True)

        yield publish
    finally:
        lock.release(remove=True)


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
