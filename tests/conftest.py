"""Shared fixtures: the real sample data location (never skipped silently), a private read cache."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

if not torch.cuda.is_available():
    # Triton reads TRITON_INTERPRET once, when it is first imported, and importing Lightning
    # imports it: set it before any test module is collected, so that the Triton kernels run in
    # the interpreter on CPU tensors (tests/geometry/test_triton.py) whatever ran first.
    os.environ.setdefault("TRITON_INTERPRET", "1")


def sample_data_root() -> Path:
    """The directory named by ``ONTRACK_SAMPLE_DATA``; fails the test if it is missing."""
    value = os.environ.get("ONTRACK_SAMPLE_DATA")
    if not value:
        pytest.fail(
            "ONTRACK_SAMPLE_DATA is not set: point it at the shared sample data "
            "(e.g. export ONTRACK_SAMPLE_DATA=../shared/data); real-data tests must not be skipped"
        )
    root = Path(value)
    if not (root / "nuscenes-prediction-samples").is_dir():
        pytest.fail(f"ONTRACK_SAMPLE_DATA={value} does not contain nuscenes-prediction-samples/")
    return root


@pytest.fixture(scope="session", autouse=True)
def private_read_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The session's read cache: a temporary directory, never the user's home.

    Every test that reads a raw source goes through the read cache (and so do the processes
    the tests start, which inherit the environment); ``ONTRACK_NO_READ_CACHE`` set by a user
    is taken off so that the suite runs the same everywhere.
    """
    from ontrack.data.cache.read_cache import NO_READ_CACHE_ENV, READ_CACHE_ENV

    directory = tmp_path_factory.mktemp("read-cache")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(READ_CACHE_ENV, str(directory))
        patch.delenv(NO_READ_CACHE_ENV, raising=False)
        yield directory


@pytest.fixture(scope="session")
def sample_data() -> Path:
    """Root of the real nuScenes / Argoverse 2 samples."""
    return sample_data_root()


@pytest.fixture
def lightning_notices() -> Iterator[list[str]]:
    """What Lightning's rank-zero logger passes on, as in a fresh process.

    The filters earlier tests installed are taken off for the test (and put back after it), so
    that the code under test must install its own; the messages that pass its filters are
    collected in the yielded list.
    """
    import logging

    notices: list[str] = []

    class Record(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            notices.append(record.getMessage())

    log = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    earlier = list(log.filters)
    for f in earlier:
        log.removeFilter(f)
    handler = Record()
    log.addHandler(handler)
    try:
        yield notices
    finally:
        log.removeHandler(handler)
        for f in list(log.filters):
            log.removeFilter(f)
        for f in earlier:
            log.addFilter(f)


@pytest.fixture
def single_thread() -> Iterator[None]:
    """Torch on one thread for the test (tiny trainings: threads only add overhead), then back."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def real_export(sample_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ontrack data export`` of the whole sample-data tree (every real source)."""
    from ontrack.data.export import export_samples

    path = tmp_path_factory.mktemp("export") / "samples.parquet"
    export_samples(sample_data, path)
    return path


@pytest.fixture(scope="session")
def nuscenes_export(sample_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The export of the nuScenes prediction samples (43 samples with instance/sample tokens)."""
    from ontrack.data.export import export_samples

    path = tmp_path_factory.mktemp("export-nu") / "samples.parquet"
    export_samples(sample_data / "nuscenes-prediction-samples", path)
    return path


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny AutoBots trained for 2 steps (for evaluation plumbing, not for accuracy)."""
    from ontrack.training.run import prepare_run, train

    run_dir = tmp_path_factory.mktemp("run")
    settings, cfg = prepare_run(
        [
            "model=autobots_tiny",
            "data.synthetic_scenes=8",
            "data.batch_size=4",
            "trainer.max_steps=2",
            "trainer.enable_progress_bar=false",
            "trainer.num_threads=1",
            f"run_dir={run_dir}",
        ]
    )
    train(settings, cfg, print_summary=False)
    return settings.last_checkpoint
