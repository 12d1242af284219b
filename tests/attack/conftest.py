"""Real samples for the scene-attack tests, with their drivable areas read straight from the files.

The oracle geometry (shapely) comes from the ScenarioNet pickles through ``tests.real_maps``,
independently of the readers and of the edge arrays the attack warps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry.base import BaseGeometry

from ontrack.data.readers.scenarionet import read_scenarionet_pickle
from ontrack.data.samples import AgentSample, extract_samples, to_agent
from tests.real_maps import nuscenes_sample_area, nuscenes_sample_files

#: Samples used by the tests (the benchmark script measures all of them).
NUM_SAMPLES = 6


@dataclass(frozen=True)
class RealSample:
    sample: AgentSample
    area: BaseGeometry  # even-odd fill of the file's boundary rings, agent frame, 150 m around


def _agent_frame(geometry: BaseGeometry, sample: AgentSample) -> BaseGeometry:
    origin, yaw = sample.origin, np.asarray(sample.yaw)
    return shapely.transform(geometry, lambda xy: to_agent(xy, origin, yaw))


@pytest.fixture(scope="session")
def real_samples(sample_data: Path) -> list[RealSample]:
    out = []
    for path in nuscenes_sample_files(sample_data)[:: 43 // NUM_SAMPLES][:NUM_SAMPLES]:
        (sample,), skipped = extract_samples(read_scenarionet_pickle(path))
        assert not skipped
        area = nuscenes_sample_area(path)
        local = _agent_frame(area.geometry, sample)
        out.append(RealSample(sample, local.intersection(shapely.box(-150, -150, 150, 150))))
    return out
