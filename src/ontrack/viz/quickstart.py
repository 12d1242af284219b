"""The quick start's figure: constant-speed modes and the same modes after refinement.

``ontrack demo --figure FILE.png`` (and ``scripts/quickstart_figure.py``, which makes
``docs/quickstart_modes.png``) draw a few of the demo's synthetic scenes, in the target's frame:
the drivable area, the centrelines with their direction, the ground-truth future, and the six
modes before (top row) and after (bottom row) the gradient descent on the auxiliary losses, off-road
points marked. Beneath, the table ``ontrack demo`` prints: every metric over all the demo's scenes,
before and after. The PNG carries the same numbers and the demo's arguments as text metadata
(:data:`METADATA_KEY`), so that a test can tell when the committed figure no longer matches what
the quick start computes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from torch import Tensor

    from ontrack.maps import Centerlines, DrivableArea

__all__ = [
    "METADATA_KEY",
    "QuickStartBatch",
    "metrics_table",
    "plot_quick_start",
    "read_quick_start_record",
    "save_quick_start",
]

#: The PNG text key holding ``{"arguments": {...}, "results": {...}}`` of the figure's demo run.
METADATA_KEY = "ontrack demo"
#: Distinct colours of the six modes, so that a mode can be followed from row to row.
_MODE_COLOURS = ("tab:blue", "tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:cyan")


class QuickStartBatch(Protocol):
    """What the figure needs of the demo's batch (:class:`ontrack.demo.DemoBatch`).

    Attributes:
        pred: ``(B, M, T, 2)`` constant-speed modes in each target's frame, metres.
        gt: ``(B, T, 2)`` ground-truth futures, same frames.
        area: the scenes' drivable areas, same frames.
        centerlines: the scenes' centrelines, same frames.
    """

    @property
    def pred(self) -> Tensor: ...  # noqa: D102

    @property
    def gt(self) -> Tensor: ...  # noqa: D102

    @property
    def area(self) -> DrivableArea: ...  # noqa: D102

    @property
    def centerlines(self) -> Centerlines: ...  # noqa: D102


def metrics_table(results: Mapping[str, Mapping[str, float]], steps: int) -> str:
    """The demo's table as fixed-width text: one line per metric, before and after (3 decimals).

    Args:
        results: ``{"initial": metrics, "refined": metrics}`` as :func:`ontrack.demo.run_demo`
            returns them.
        steps: the refinement steps (the second column's heading).
    """
    after = f"after {steps} steps"
    lines = [f"{'metric':<22}{'constant speed':>16}{after:>18}"]
    for name, value in results["initial"].items():
        lines.append(f"{name:<22}{value:>16.3f}{results['refined'][name]:>18.3f}")
    return "\n".join(lines)


def _offroad_points(batch: QuickStartBatch, pred: Tensor, index: int) -> np.ndarray:
    from ontrack.viz.drawing import outside_area

    return outside_area(batch.area[index : index + 1], pred[index].detach().cpu().numpy())


def _shown_scenes(batch: QuickStartBatch, count: int) -> list[int]:
    """The ``count`` scenes whose constant-speed modes have the most off-road points."""
    offroad = [int(_offroad_points(batch, batch.pred, b).sum()) for b in range(len(batch.pred))]
    return sorted(np.argsort(-np.array(offroad), kind="stable")[:count].tolist())


def _draw_panel(ax: Axes, batch: QuickStartBatch, pred: Tensor, index: int, extent: Any) -> None:
    from ontrack.viz.drawing import GROUND_TRUTH, draw_lanes, draw_mode_lines, fill_area

    lanes = batch.centerlines[index : index + 1]
    keep = lanes.mask[0].numpy()
    fill_area(ax, batch.area[index : index + 1], extent)
    draw_lanes(
        ax,
        lanes.points[0].numpy()[keep],
        lanes.yaw[0].numpy()[keep],
        lanes.polyline[0].numpy()[keep],
        extent,
    )
    gt = batch.gt[index].numpy()
    ax.plot(gt[:, 0], gt[:, 1], color=GROUND_TRUTH, lw=2.2, ls="--", zorder=6)
    ax.plot(0, 0, "*", color="black", ms=9, zorder=7)
    modes = pred[index].detach().cpu().numpy()
    draw_mode_lines(ax, modes, _MODE_COLOURS, _offroad_points(batch, pred, index))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=7, labelpad=1)
    ax.set_ylabel("y [m]", fontsize=7, labelpad=1)


def plot_quick_start(
    batch: QuickStartBatch,
    refined: Tensor,
    results: Mapping[str, Mapping[str, float]],
    arguments: Mapping[str, int],
    *,
    count: int = 3,
) -> Figure:
    """The quick start's figure (module docstring).

    Args:
        batch: the demo's batch (its constant-speed modes are the top row).
        refined: ``(B, M, T, 2)`` the modes after refinement (the bottom row).
        results: the demo's metrics over all scenes, before and after (the table).
        arguments: the demo's ``scenes``, ``seed`` and ``steps``.
        count: how many scenes to draw: those whose constant-speed modes leave the road most.

    Returns:
        The figure; its axes per drawn scene, left to right: the constant-speed panel, then the
        refined one; last the axes of the table.
    """
    from matplotlib.figure import Figure

    from ontrack.viz.drawing import content_extent, legend_handles

    shown = _shown_scenes(batch, min(count, len(batch.pred)))
    fig = Figure(figsize=(3.6 * len(shown), 9.6), dpi=100, layout="constrained")
    layout = fig.add_gridspec(3, len(shown), height_ratios=(1.0, 1.0, 0.42))
    rows = (("constant-speed modes", batch.pred), (f"after {arguments['steps']} steps", refined))
    for col, b in enumerate(shown):
        drawn = [batch.gt[b].numpy(), batch.pred[b].numpy(), refined[b].detach().cpu().numpy()]
        extent = content_extent(drawn)
        for row, (label, pred) in enumerate(rows):
            ax = fig.add_subplot(layout[row, col])
            _draw_panel(ax, batch, pred, b, extent)
            ax.set_title(f"scene {b}: {label}", fontsize=8)
    table = fig.add_subplot(layout[2, :])
    table.axis("off")
    text = metrics_table(results, int(arguments["steps"]))
    table.text(0.5, 0.5, text, ha="center", va="center", family="monospace", fontsize=8)
    handles = legend_handles(modes=True, offroad=True, agents=False, mode_label="six modes")
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    fig.suptitle(
        f"ontrack demo --scenes {arguments['scenes']} --seed {arguments['seed']} --steps "
        f"{arguments['steps']} (table: all {arguments['scenes']} scenes)",
        fontsize=9,
    )
    return fig


def save_quick_start(
    fig: Figure,
    out: str | os.PathLike[str],
    results: Mapping[str, Mapping[str, float]],
    arguments: Mapping[str, int],
) -> None:
    """Write the figure to a new PNG with its demo run as metadata (:data:`METADATA_KEY`).

    Raises:
        ValueError: for an ``out`` that is not a ``.png`` file.
        FileExistsError: ``out`` exists or another process is writing it (never overwritten).
    """
    from ontrack.io import claim_output_file

    path = Path(out)
    if path.suffix.lower() != ".png":
        raise ValueError(f"--figure {path}: expected a .png file (it carries the demo's numbers)")
    record = json.dumps({"arguments": dict(arguments), "results": results}, sort_keys=True)
    with claim_output_file(path, what=f"--figure {path}") as publish:
        publish(lambda f: fig.savefig(f, format="png", metadata={METADATA_KEY: record}))


def read_quick_start_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``{"arguments": ..., "results": ...}`` a quick-start PNG carries.

    Raises:
        ValueError: naming the file when it carries no such record.
    """
    from PIL import Image

    with Image.open(path) as image:
        text = getattr(image, "text", {}).get(METADATA_KEY)
    if text is None:
        raise ValueError(
            f"{path}: no {METADATA_KEY!r} metadata (not made by ontrack demo --figure)"
        )
    record: dict[str, Any] = json.loads(text)
    return record
