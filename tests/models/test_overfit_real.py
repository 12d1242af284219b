"""Both models overfit a small batch of real nuScenes samples."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ontrack.data.readers import read_scenes
from ontrack.data.samples import SampleConfig, collate_samples, extract_samples
from ontrack.models import build_model
from tests.models._train import overfit


@pytest.fixture(scope="module")
def real_batch():  # type: ignore[no-untyped-def]
    root = os.environ.get("ONTRACK_SAMPLE_DATA")
    if not root:
        pytest.fail("ONTRACK_SAMPLE_DATA is not set: the real-data tests must not be skipped")
    config = SampleConfig(num_agents=8, max_polylines=64)
    samples = []
    for scene in read_scenes(Path(root) / "nuscenes-prediction-samples"):
        samples.extend(extract_samples(scene, config)[0])
        if len(samples) >= 6:
            break
    return collate_samples(samples[:6])


@pytest.mark.parametrize(("name", "steps"), [("autobots", 400), ("wayformer", 500)])
def test_overfits_a_real_batch(real_batch, name: str, steps: int) -> None:  # type: ignore[no-untyped-def]
    model = build_model(name, preset="tiny", future_steps=real_batch.future.shape[1])
    losses, ade = overfit(model, real_batch, steps)
    assert losses[-1] < losses[0]
    assert ade < 0.5, f"{name}: minADE {ade:.3f} m on the real batch after {steps} steps"
