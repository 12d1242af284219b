"""Atomic writes, JSON of results, and output directories that are never reused."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from ontrack.io import (
    LOCK_FILE,
    IncompleteOutputError,
    OutputBusyError,
    OutputExistsError,
    OutputLock,
    atomic_write_bytes,
    atomic_write_json,
    check_complete,
    claim_output_dir,
    claim_output_file,
    fresh_output_dir,
    lock_state,
    remove_stale_temporaries,
    to_jsonable,
)


@dataclass
class _Settings:
    name: str
    values: tuple[float, ...]


def test_to_jsonable_types() -> None:
    value = {
        "settings": _Settings("a", (1.0, math.nan)),
        "array": np.arange(3, dtype=np.int64),
        "scalar": np.float32(0.5),
        "path": Path("/x/y"),
        "tensor": torch.tensor([1.5, math.inf]),
    }
    assert to_jsonable(value) == {
        "settings": {"name": "a", "values": [1.0, None]},
        "array": [0, 1, 2],
        "scalar": 0.5,
        "path": "/x/y",
        "tensor": [1.5, None],
    }
    with pytest.raises(TypeError, match="cannot write a object as JSON"):
        to_jsonable(object())


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"
    atomic_write_json(target, {"a": 1})

    def explode(f: object) -> None:
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write_bytes(target, explode)
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


def test_fresh_output_dir_refuses_results(tmp_path: Path) -> None:
    out = fresh_output_dir(tmp_path / "eval" / "run1")
    assert out.is_dir()
    assert fresh_output_dir(out) == out  # empty: fine
    (out / "per_sample.parquet").write_bytes(b"results")
    with pytest.raises(OutputExistsError, match="already exists and is not empty"):
        fresh_output_dir(out)
    assert (out / "per_sample.parquet").read_bytes() == b"results"


def test_claimed_dir_is_exclusive_while_written(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    with claim_output_dir(out) as d:
        assert (d / LOCK_FILE).is_file()
        with (
            pytest.raises(OutputBusyError, match=rf"being written by pid {os.getpid()}"),
            claim_output_dir(out),
        ):
            pass
        with pytest.raises(IncompleteOutputError, match="still being written"):
            check_complete(out)
        (d / "summary.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]  # lock removed last
    check_complete(out)
    with (
        pytest.raises(OutputExistsError, match="already exists and is not empty"),
        claim_output_dir(out),
    ):
        pass
    assert (out / "summary.json").read_text() == "{}"


def test_failed_claim_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "a" / "eval"
    with pytest.raises(RuntimeError, match="scoring failed"), claim_output_dir(out) as d:
        (d / "per_sample.parquet").write_bytes(b"partial")
        (d / "ranks").mkdir()
        raise RuntimeError("scoring failed")
    assert not out.exists()
    empty = tmp_path / "given"
    empty.mkdir()
    with pytest.raises(KeyboardInterrupt), claim_output_dir(empty) as d:
        (d / "x").write_text("partial")
        raise KeyboardInterrupt
    assert empty.is_dir() and not any(empty.iterdir())  # the user's directory stays


def test_claim_refuses_files_and_unwritable_places(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("user data")
    with pytest.raises(OutputExistsError, match="is a file"), claim_output_dir(blocker):
        pass
    with pytest.raises(OutputExistsError, match="cannot create"), claim_output_dir(blocker / "sub"):
        pass
    with (
        pytest.raises(OutputExistsError, match="cannot create its directory"),
        claim_output_file(blocker / "report.md"),
    ):
        pass
    assert blocker.read_text() == "user data"


_HOLD_CLAIM = """
import sys, time
from ontrack.io import claim_output_dir
with claim_output_dir(sys.argv[1]) as d:
    (d / "per_sample.parquet").write_bytes(b"partial")
    print("claimed", flush=True)
    time.sleep(60)
"""


def test_killed_writer_leaves_a_directory_no_one_trusts(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLD_CLAIM, str(out)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "claimed"
        assert lock_state(out / LOCK_FILE) == "held"
        with pytest.raises(OutputBusyError, match=rf"pid {proc.pid}"), claim_output_dir(out):
            pass
    finally:
        proc.kill()
        proc.wait()
    assert lock_state(out / LOCK_FILE) == "stale"  # the OS released the lock
    with pytest.raises(IncompleteOutputError, match="stopped before it finished"):
        check_complete(out)
    with pytest.raises(IncompleteOutputError, match="incomplete output"), claim_output_dir(out):
        pass
    assert (out / "per_sample.parquet").read_bytes() == b"partial"  # never deleted by others


_RACE = """
import sys, time
from ontrack.io import OutputExistsError, claim_output_dir, claim_output_file
kind, path, start = sys.argv[1], sys.argv[2], float(sys.argv[3])
time.sleep(max(0.0, start - time.time()))
try:
    if kind == "dir":
        with claim_output_dir(path) as d:
            time.sleep(0.2)
            (d / "who").write_text(sys.argv[4])
    else:
        with claim_output_file(path) as publish:
            time.sleep(0.2)
            publish(lambda f: f.write(sys.argv[4].encode()))
except OutputExistsError as exc:
    print(exc)
    sys.exit(2)
"""


@pytest.mark.parametrize("kind", ["dir", "file"])
def test_processes_started_together_never_both_succeed(tmp_path: Path, kind: str) -> None:
    out = tmp_path / ("eval" if kind == "dir" else "report.md")
    start = time.time() + 1.5
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _RACE, kind, str(out), str(start), f"writer{k}"],
            stdout=subprocess.PIPE,
            text=True,
        )
        for k in range(4)
    ]
    codes = [p.wait(timeout=60) for p in procs]
    assert sorted(codes) == [0, 2, 2, 2], codes
    winner = f"writer{codes.index(0)}"
    written = (out / "who") if kind == "dir" else out
    assert written.read_text() == winner
    for p, code in zip(procs, codes, strict=True):
        assert p.stdout is not None
        message = p.stdout.read()
        if code == 2:
            assert str(out) in message and ("being written" in message or "exists" in message)
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no lock or staged file


def test_claimed_file_is_published_once(tmp_path: Path) -> None:
    target = tmp_path / "fig.png"
    with claim_output_file(target) as publish:
        publish(lambda f: f.write(b"first"))
        with pytest.raises(OutputExistsError, match="already exists"):
            publish(lambda f: f.write(b"second"))
    assert target.read_bytes() == b"first"
    with pytest.raises(OutputExistsError, match="already exists"), claim_output_file(target):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"]


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "checkpoints").mkdir()
    stale = tmp_path / "checkpoints" / f".last.ckpt.tmp-{dead.pid}"
    stale.write_bytes(b"")
    mine = tmp_path / f".summary.json.tmp-{os.getpid()}"
    mine.write_bytes(b"{")
    other = tmp_path / ".notes.tmp-x"  # not one of ours
    other.write_text("user file")
    kept = tmp_path / "checkpoints" / "last.ckpt"
    kept.write_bytes(b"weights")
    assert remove_stale_temporaries(tmp_path) == 1
    assert not stale.exists() and mine.exists() and other.exists() and kept.exists()


_HOLD = """
import sys
from ontrack.io import OutputLock
lock = OutputLock.acquire(sys.argv[1], "cache job")
print("held", flush=True)
sys.stdin.readline()
lock.release(remove=True)
"""


def test_a_waiting_claim_is_taken_when_its_holder_is_done(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / ".prepare-0-of-1.lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdin is not None
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(OutputBusyError, match=rf"cache job: being written by pid {holder.pid}"):
            OutputLock.acquire(path, "cache job")
        # the holder lets go once this process says it waits (its message), never before
        taken: list[OutputLock] = []
        waiter = threading.Thread(
            target=lambda: taken.append(OutputLock.acquire(path, "cache job", wait=True))
        )
        waiter.start()
        said = ""
        deadline = time.monotonic() + 60
        while "waiting for" not in said and time.monotonic() < deadline:
            time.sleep(0.01)
            said += capsys.readouterr().err
        assert f"cache job: waiting for pid {holder.pid}" in said
        assert not taken  # still blocked
        holder.stdin.write("go\n")
        holder.stdin.flush()
        waiter.join(timeout=60)
        assert holder.wait(timeout=60) == 0
    finally:
        holder.kill()
    (lock,) = taken
    assert lock_state(path) == "held" and f"pid {os.getpid()}" in path.read_text()
    lock.release(remove=True)
    assert not path.exists()
