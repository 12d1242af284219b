"""The scene-drawing primitives: off-road marking against shapely on a real nuScenes map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely
from matplotlib.figure import Figure

from ontrack.data.samples import to_world
from ontrack.data.sources import load_samples
from ontrack.viz.drawing import (
    draw_modes,
    draw_scene,
    outside_drivable_area,
    scene_extent,
    wrap_label,
)
from tests.real_maps import nuscenes_sample_area, nuscenes_sample_files


def test_outside_matches_shapely_and_modes_are_drawn(sample_data: Path) -> None:
    path = nuscenes_sample_files(sample_data)[0]
    (sample,) = load_samples(path).samples
    area = nuscenes_sample_area(path).geometry
    rng = np.random.default_rng(0)
    points = rng.uniform(-40.0, 40.0, (6, 60, 2))  # agent frame, inside the 200 m crop
    world = to_world(points, np.asarray(sample.origin), np.asarray(sample.yaw))
    flat = world.reshape(-1, 2)
    inside = shapely.contains_xy(area, flat[:, 0], flat[:, 1])
    clear = shapely.distance(area.boundary, shapely.points(flat)) > 1e-3
    got = outside_drivable_area(sample, points).reshape(-1)
    assert clear.sum() > 300 and 0 < inside.sum() < len(inside)
    np.testing.assert_array_equal(got[clear], ~inside[clear])

    fig = Figure()
    ax = fig.add_subplot()
    window = draw_scene(ax, sample, scene_extent(sample, [points]))
    assert window[1] - window[0] >= 80.0
    lines = draw_modes(ax, sample, points, np.full(6, 1 / 6))
    assert len(lines) == 6
    marked = [line for line in ax.get_lines() if line.get_label() == "off-road point"]
    assert len(marked[0].get_xdata()) == int(got.sum())


def test_wrapped_ids_keep_every_character() -> None:
    # Argoverse 2 log windows: the same log and track, 30 and 40 steps in.
    base = "3bffdcff-c3a7-38b6-a0f2-64196d130958/ae25a557-204f-4563-96ff-a7f78875d0c3"
    for width in (12, 30, 48):
        wrapped = [wrap_label(f"{base}@{step}", width) for step in (30, 40)]
        assert wrapped[0] != wrapped[1]
        for text, step in zip(wrapped, (30, 40), strict=True):
            lines = text.split("\n")
            assert "".join(lines) == f"{base}@{step}"
            assert all(len(line) <= width for line in lines)
    assert wrap_label("short id", 48) == "short id"
