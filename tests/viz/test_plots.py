"""`ontrack plot`: scene figures and the loss-weight curve from hand-made evaluation files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from matplotlib.image import imread

from ontrack.cli import main
from ontrack.data.samples import AgentSample, SampleConfig, to_world
from ontrack.data.sources import load_samples
from ontrack.formats.evaluation.files import PREDICTIONS_FILE
from ontrack.formats.evaluation.reading import EvaluationFormatError, load_evaluation
from ontrack.viz.curves import plot_curve
from ontrack.viz.drawing import CONTENT_MARGIN, MIN_EXTENT, outside_drivable_area
from ontrack.viz.plots import plot_scenes
from tests.evaluation_files import write_evaluation

SOURCE = "synthetic:3:0"


@pytest.fixture(scope="module")
def samples() -> list[AgentSample]:
    return load_samples(SOURCE).samples


def _modes(sample: AgentSample, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """Six constant-speed modes fanning out by ``spread`` radians (agent frame)."""
    speed = max(float(np.linalg.norm(sample.agent_velocity[0, -1])), 3.0)
    t = np.arange(1, 61) * 0.1
    angles = np.linspace(-spread, spread, 6)
    traj = np.stack([np.stack([speed * t * np.cos(a), speed * t * np.sin(a)], -1) for a in angles])
    prob = np.array([0.05, 0.1, 0.4, 0.25, 0.15, 0.05])
    return traj, prob


def _evaluation(
    tmp_path: Path, name: str, samples: list[AgentSample], spread: float, source: str = SOURCE
) -> Path:
    rows: dict[str, list[object]] = {k: [] for k in ("sample_id", "scenario_id", "track_id")}
    rows |= {"probability": [], "predicted_trajectory_x": [], "predicted_trajectory_y": []}
    offroad = []
    for s in samples:
        traj, prob = _modes(s, spread)
        world = to_world(traj, np.asarray(s.origin), np.asarray(s.yaw))
        offroad.append(float(outside_drivable_area(s, traj).sum()))
        for m in range(6):
            rows["sample_id"].append(s.sample_id)
            rows["scenario_id"].append(s.scenario_id)
            rows["track_id"].append(s.track_id)
            rows["probability"].append(float(prob[m]))
            rows["predicted_trajectory_x"].append(world[m, :, 0].tolist())
            rows["predicted_trajectory_y"].append(world[m, :, 1].tolist())
    ids = [s.sample_id for s in samples]
    d = write_evaluation(
        tmp_path / name,
        ids,
        {
            "min_ade": np.ones(len(ids)),
            "offroad": np.array(offroad),
            "direction": np.zeros(len(ids)),
        },
        name=name,
        settings={"data": source, "sample_config": SampleConfig().to_dict()},
    )
    pq.write_table(pa.table(rows), d / PREDICTIONS_FILE)
    return d


def test_scenes_side_by_side(tmp_path: Path, samples: list[AgentSample]) -> None:
    a = load_evaluation(_evaluation(tmp_path, "narrow", samples, 0.05))
    b = load_evaluation(_evaluation(tmp_path, "wide", samples, 0.8))
    out = tmp_path / "fig.png"
    fig = plot_scenes([a, b], out, worst="offroad", count=2, of="wide")
    image = imread(out)
    assert image.shape[0] > 600 and image.shape[1] > 700
    assert image.std() > 0.05  # not a blank canvas
    axes = fig.axes[:-1]  # the last one is the colour bar
    assert len(axes) == 4
    # Each panel: 6 mode lines coloured by probability on top of the scene.
    wide_order = np.argsort(-b.metrics["offroad"])
    first = axes[0].get_title().split("\n")[0]
    assert first == samples[int(wide_order[0])].sample_id
    for ax in axes:
        colours = {
            tuple(line.get_color()) for line in ax.get_lines() if line.get_linewidth() == 1.6
        }
        assert len(colours) >= 4  # 6 modes, 4 distinct probabilities
    # Off-road points marked where the wide fan leaves the road, as the oracle says.
    marked = [line for line in axes[1].get_lines() if line.get_label() == "off-road point"]
    sample = samples[int(wide_order[0])]
    traj, _ = _modes(sample, 0.8)
    expected = int(outside_drivable_area(sample, traj).sum())
    assert expected > 0
    assert len(marked) == 1 and len(marked[0].get_xdata()) == expected


def test_real_scenes_whole_ids_zoom_units_and_legend(sample_data: Path, tmp_path: Path) -> None:
    """Real nuScenes samples (112-character ids that differ only in their middle and end)."""
    src = tmp_path / "src"
    src.mkdir()
    real = sorted((sample_data / "nuscenes-prediction-samples" / "nuscenes_0").glob("sd_*.pkl"))
    for f in real[:2]:
        (src / f.name).write_bytes(f.read_bytes())
    samples = load_samples(str(src)).samples
    assert len(samples) == 2 and all(len(s.sample_id) > 52 for s in samples)
    e = load_evaluation(_evaluation(tmp_path, "e", samples, 0.3, source=str(src)))
    ids = [s.sample_id for s in samples]
    fig = plot_scenes([e], tmp_path / "zoom.png", sample_ids=ids)
    axes = fig.axes[:-1]
    for ax, sample in zip(axes, samples, strict=True):
        title = ax.get_title().splitlines()
        assert "".join(title[:-1]) == sample.sample_id  # never cut: wrapped, every character
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
        # Zoomed to the content: history, future and modes inside, a margin of metres around.
        traj, _ = _modes(sample, 0.3)
        content = np.concatenate(
            [
                sample.agent_position[0][sample.agent_valid[0]],
                sample.future[sample.future_valid],
                traj.reshape(-1, 2),
            ]
        )
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert (content[:, 0] > x0).all() and (content[:, 0] < x1).all()
        assert (content[:, 1] > y0).all() and (content[:, 1] < y1).all()
        span = float((content.max(0) - content.min(0)).max())
        assert x1 - x0 <= max(span + 2 * CONTENT_MARGIN, MIN_EXTENT) + 1e-6
    names = [t.get_text() for t in fig.legends[0].get_texts()]
    for element in ("drivable area", "centrelines", "target history", "target future", "modes",
                    "other agents"):  # fmt: skip
        assert any(element in name for name in names), (element, names)

    wide = plot_scenes([e], tmp_path / "wide.png", sample_ids=ids[:1], radius=60.0)
    assert wide.axes[0].get_xlim() == (-60.0, 60.0) and wide.axes[0].get_ylim() == (-60.0, 60.0)
    with pytest.raises(ValueError, match="--radius"):
        plot_scenes([e], tmp_path / "bad.png", sample_ids=ids[:1], radius=0.0)
    assert not (tmp_path / "bad.png").exists()


def test_sample_id_and_formats(tmp_path: Path, samples: list[AgentSample]) -> None:
    d = _evaluation(tmp_path, "e", samples, 0.3)
    for suffix in ("svg", "pdf"):
        out = tmp_path / f"one.{suffix}"
        code = main(["plot", str(d), "--sample-id", samples[1].sample_id, "--out", str(out)])
        assert code == 0 and out.stat().st_size > 10_000
    assert (tmp_path / "one.svg").read_text().lstrip().startswith("<?xml")
    assert (tmp_path / "one.pdf").read_bytes().startswith(b"%PDF")


def test_plot_errors(
    tmp_path: Path, samples: list[AgentSample], capsys: pytest.CaptureFixture[str]
) -> None:
    d = _evaluation(tmp_path, "e", samples, 0.3)
    e = load_evaluation(d)
    with pytest.raises(ValueError, match="--sample-id: 'nope' not in synthetic:3:0"):
        plot_scenes([e], tmp_path / "x.png", sample_ids=["nope"])
    with pytest.raises(ValueError, match=r"expected a \.png, \.svg, \.pdf file"):
        plot_scenes([e], tmp_path / "x.jpg", sample_ids=[samples[0].sample_id])
    with pytest.raises(ValueError, match="either --sample-id"):
        plot_scenes([e], tmp_path / "x.png")
    (tmp_path / "taken.png").write_bytes(b"mine")
    assert main(["plot", str(d), "--worst", "offroad", "--out", str(tmp_path / "taken.png")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "taken.png").read_bytes() == b"mine"
    with pytest.raises(EvaluationFormatError, match=r"run_config.aux is missing"):
        plot_curve([e], tmp_path / "c.png")


def test_loss_weight_curve(tmp_path: Path) -> None:
    evaluations = []
    for alpha, off in ((0.0, 2.0), (0.01, 1.5), (0.1, 0.5)):
        d = write_evaluation(
            tmp_path / f"a{alpha}",
            [f"s{i}/1@0" for i in range(5)],
            {"min_ade": np.full(5, 1.0 + alpha), "offroad": np.full(5, off)},
            settings={
                "run_config": {
                    "aux": {
                        "type": "none" if alpha == 0 else "offroad",
                        "weights": {"alpha": alpha},
                    }
                }
            },
        )
        summary = json.loads((d / "summary.json").read_text())
        summary["metrics"] = {
            "offroad": {"estimate": off, "low": off - 0.1, "high": off + 0.2, "count": 5},
            "min_ade": {"estimate": 1.0 + alpha, "low": 0.9, "high": 1.3, "count": 5},
        }
        (d / "summary.json").write_text(json.dumps(summary))
        evaluations.append(load_evaluation(d))
    out = tmp_path / "curve.png"
    fig = plot_curve(evaluations[::-1], out)
    assert imread(out).shape[1] > 600
    off_ax = fig.axes[0]
    line = off_ax.get_lines()[0]
    np.testing.assert_allclose(line.get_xdata(), [0.0, 0.01, 0.1])
    np.testing.assert_allclose(line.get_ydata(), [2.0, 1.5, 0.5])
    # The error bars span the summaries' intervals.
    segments = off_ax.collections[0].get_segments()
    np.testing.assert_allclose([s[:, 1] for s in segments], [[1.9, 2.2], [1.4, 1.7], [0.4, 0.7]])
