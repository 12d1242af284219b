"""Figures of evaluations: modes in their scenes (the paper's Figure 3).

:func:`plot_scenes` draws chosen samples, one row each, with one panel per evaluation: the scene
(:mod:`ontrack.viz.drawing`) and every mode the evaluation predicted, coloured by probability,
off-road points marked. The scenes come from the source an evaluation was scored on
(``settings["data"]`` and ``settings["sample_config"]`` of its summary, read with
:func:`~ontrack.data.sources.load_samples`); the modes from its ``predictions.parquet`` (world
frame), mapped to the agent frame with :func:`~ontrack.data.samples.to_agent`.

With ``attack=(kind, power)`` every evaluation gets two panels per sample: the original scene
with its modes, and the attacked scene (rebuilt with :func:`ontrack.attack.attack_sample`, the
deterministic warp the evaluation applied) with the modes the model predicted on it, read from
the evaluation's ``attacked_predictions.parquet`` (written by ``ontrack evaluate CKPT --attack``;
the plot never re-runs a model, so what it draws is what was scored).

The figure is written to the file named by ``out`` (PNG, SVG or PDF by its extension) and
returned. The loss-weight curve (Figure 4) is :mod:`ontrack.viz.curves`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ontrack.formats.evaluation.files import NO_ATTACK, variant_label
from ontrack.formats.evaluation.reading import (
    Evaluation,
    EvaluationFormatError,
    SamplePredictions,
    load_predictions,
    row_keys,
)
from ontrack.metrics import metric_spec
from ontrack.viz.files import check_out, save_figure

if TYPE_CHECKING:
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    from ontrack.data.samples import AgentSample

__all__ = [
    "WORST_METRICS",
    "plot_sample",
    "plot_scenes",
]

#: Metrics ``--worst`` ranks by (largest first).
WORST_METRICS = ("offroad", "direction", "min_ade")


def _pick(evaluations: Sequence[Evaluation], of: str | None) -> Evaluation:
    if of is None:
        return evaluations[0]
    for e in evaluations:
        if of in (e.name, str(e.path), e.path.name):
            return e
    raise ValueError(f"--of: no evaluation named {of!r} ({', '.join(e.name for e in evaluations)})")


def worst_samples(evaluation: Evaluation, metric: str, count: int) -> list[str]:
    """The ``count`` original-scene samples with the largest ``metric`` (NaN ones left out).

    Raises:
        ValueError: for an unknown metric column or a count below 1.
    """
    if count < 1:
        raise ValueError(f"--count: expected a positive number of samples, got {count}")
    if metric not in evaluation.metrics:
        raise ValueError(f"{evaluation.path}: no {metric!r} column to rank samples by")
    values = evaluation.metrics[metric]
    rows = np.flatnonzero(evaluation.original & np.isfinite(values))
    order = rows[np.argsort(-values[rows], kind="stable")][:count]
    return [str(evaluation.sample_id[i]) for i in order]


def _load_scene_samples(evaluation: Evaluation, sample_ids: Sequence[str]) -> list[AgentSample]:
    from ontrack.data.samples import SampleConfig
    from ontrack.data.sources import is_cache_dir, load_samples

    settings = evaluation.settings
    source = settings.data
    if not source:
        raise EvaluationFormatError(
            f"{evaluation.path}/summary.json: settings.data is missing (the plot reads the "
            "scenes from the evaluated source)"
        )
    config = None
    if not is_cache_dir(source):
        try:
            config = SampleConfig(**settings.sample_config)
        except TypeError as exc:
            raise EvaluationFormatError(
                f"{evaluation.path}/summary.json: settings.sample_config: {exc}"
            ) from exc
    try:
        loaded = load_samples(source, config, sample_ids=sample_ids)
    except FileNotFoundError as exc:
        raise FileNotFoundError(
            f"{evaluation.path}/summary.json: settings.data {source!r} cannot be read ({exc})"
        ) from exc
    by_id = {s.sample_id: s for s in loaded.samples}
    missing = [s for s in sample_ids if s not in by_id]
    if missing:
        raise ValueError(
            f"--sample-id: {', '.join(repr(m) for m in missing[:3])} not in {source} "
            f"({loaded.windows} samples)"
        )
    return [by_id[s] for s in sample_ids]


def _metric_text(
    evaluation: Evaluation, sample_id: str, attack: tuple[str, float] | None = None
) -> str:
    kind, power = attack if attack is not None else (NO_ATTACK, 0.0)
    key = row_keys(
        np.array([sample_id], object), np.array([kind], object), np.array([float(power)])
    )[0]
    hit = np.flatnonzero(evaluation.keys == key)
    if len(hit) == 0:
        return "not evaluated"
    i = int(hit[0])
    parts = []
    for metric in ("min_ade", "offroad", "direction"):
        v = evaluation.values(metric)[i]
        if math.isfinite(v):
            parts.append(f"{metric_spec(metric).label} {v:.2f}")
    return ", ".join(parts)


def plot_scenes(
    evaluations: Sequence[Evaluation],
    out: str | os.PathLike[str],
    *,
    sample_ids: Sequence[str] | None = None,
    worst: str | None = None,
    count: int = 3,
    of: str | None = None,
    panel_size: float = 4.2,
    attack: tuple[str, float] | None = None,
    radius: float | None = None,
) -> Figure:
    """Draw samples with the modes of every evaluation (module docstring).

    Args:
        evaluations: one panel each, in order; the scenes come from the first one's source.
        out: new ``.png``, ``.svg`` or ``.pdf`` file.
        sample_ids: the samples to draw (one row each).
        worst: instead, the ``count`` samples with the largest value of this metric
            (:data:`WORST_METRICS`) in the evaluation ``of``.
        count: how many ``worst`` samples.
        of: name or directory of the evaluation ``worst`` ranks by (the first when None).
        panel_size: inches per panel.
        attack: also draw this scene-attack variant ``(kind, power)`` next to each original
            panel (module docstring).
        radius: half-side in metres of every panel's window, centred on the target; None
            zooms each row to its content: the target's history and future and every mode
            drawn in the row, plus a margin (:func:`~ontrack.viz.drawing.scene_extent`).

    Returns:
        The figure (axes ``[row][col]``: sample ``row``, evaluation ``col``; with ``attack``,
        evaluation ``col // 2``, the attacked scene in the odd columns).

    Raises:
        ValueError: for neither or both of ``sample_ids`` and ``worst``, an unknown sample or
            metric, a bad ``out`` extension, or a ``radius`` that is not positive.
        FileExistsError: if ``out`` exists.
        EvaluationFormatError: for a summary without the settings that locate the scenes, or
            a malformed predictions file.
    """
    path = check_out(out)
    if radius is not None and not radius > 0:
        raise ValueError(f"--radius: expected a positive number of metres, got {radius}")
    if not evaluations:
        raise ValueError("plot: expected at least one evaluation directory")
    ids = _chosen_samples(evaluations, sample_ids, worst, count, of)
    samples = _load_scene_samples(evaluations[0], ids)
    # Panels: (evaluation, attack variant or None), one column each.
    panels: list[tuple[Evaluation, tuple[str, float] | None]] = []
    for e in evaluations:
        panels.append((e, None))
        if attack is not None:
            panels.append((e, (attack[0], float(attack[1]))))
    predictions = [load_predictions(e, ids, a) for e, a in panels]
    scenes = _panel_scenes(samples, evaluations, attack)
    modes = [_agent_modes(sample, predictions) for sample in samples]
    norm = _probability_scale(modes)
    fig = _draw_grid(samples, panels, scenes, modes, norm, panel_size, radius)
    save_figure(fig, path)
    return fig


def _chosen_samples(
    evaluations: Sequence[Evaluation],
    sample_ids: Sequence[str] | None,
    worst: str | None,
    count: int,
    of: str | None,
) -> list[str]:
    """The sample ids a scene figure draws: those given, or the ``worst`` of ``of``."""
    if (sample_ids is None) == (worst is None):
        raise ValueError("plot: give either --sample-id (repeatable) or --worst METRIC")
    if worst is None:
        return list(dict.fromkeys(sample_ids or ()))
    if worst not in WORST_METRICS:
        raise ValueError(f"--worst: expected one of {', '.join(WORST_METRICS)}, got {worst!r}")
    ids = worst_samples(_pick(evaluations, of), worst, count)
    if not ids:
        raise ValueError(f"--worst {worst}: no sample has a finite value")
    return ids


def _panel_scenes(
    samples: Sequence[AgentSample],
    evaluations: Sequence[Evaluation],
    attack: tuple[str, float] | None,
) -> list[list[AgentSample]]:
    """Per sample, the scene of each panel: the original, alternating with the attacked one.

    The attacked scene is rebuilt as the first evaluation attacked it (its protocol and speed
    correction, from its summary).
    """
    if attack is None:
        return [[s] * len(evaluations) for s in samples]
    from ontrack.attack import attack_sample, parse_variants

    parse_variants(f"{attack[0]}:{attack[1]}")  # a clear error for an unknown kind
    settings = evaluations[0].settings
    protocol = settings.attack_protocol or "faithful"
    bent = [
        attack_sample(
            s,
            attack[0],
            float(attack[1]),
            speed_correction=settings.speed_correction,
            protocol=protocol,
        )
        for s in samples
    ]
    return [[s, b] * len(evaluations) for s, b in zip(samples, bent, strict=True)]


#: One panel's modes in the agent frame: ``(trajectories (M, T, 2), probabilities (M,))``.
Modes = tuple[NDArray[np.float64], NDArray[np.float64]]


def _agent_modes(
    sample: AgentSample, predictions: Sequence[Mapping[str, SamplePredictions]]
) -> list[Modes | None]:
    """The sample's modes in each panel's predictions, in its agent frame (None: no prediction)."""
    from ontrack.data.samples import to_agent

    row: list[Modes | None] = []
    for preds in predictions:
        p = preds.get(sample.sample_id)
        if p is None:
            row.append(None)
            continue
        traj = to_agent(
            p.trajectories,
            np.asarray(sample.origin, np.float64),
            np.asarray(sample.yaw, np.float64),
        )
        row.append((np.asarray(traj, np.float64), np.asarray(p.probabilities, np.float64)))
    return row


def _probability_scale(modes: Sequence[Sequence[Modes | None]]) -> Normalize:
    """The colour scale of the probabilities shown, so that close probabilities still differ."""
    from matplotlib.colors import Normalize

    finite = [
        float(p) for row in modes for m in row if m is not None for p in m[1] if np.isfinite(p)
    ]
    low, high = (min(finite), max(finite)) if finite else (0.0, 1.0)
    return Normalize(low, high if high > low else low + 1e-6)


def _draw_grid(
    samples: Sequence[AgentSample],
    panels: Sequence[tuple[Evaluation, tuple[str, float] | None]],
    scenes: Sequence[Sequence[AgentSample]],
    modes: Sequence[Sequence[Modes | None]],
    norm: Normalize,
    panel_size: float,
    radius: float | None,
) -> Figure:
    """One row per sample, one panel per (evaluation, variant); legend and colour bar."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.figure import Figure

    from ontrack.viz.drawing import (
        OFFROAD_LABEL,
        draw_modes,
        draw_scene,
        legend_handles,
        scene_extent,
        wrap_label,
    )

    rows, cols = len(samples), len(panels)
    fig = Figure(
        figsize=(panel_size * cols + 1.2, panel_size * rows + 0.9), dpi=100, layout="constrained"
    )
    grid = fig.subplots(rows, cols, squeeze=False)
    for r, sample in enumerate(samples):
        drawn = [m[0] for m in modes[r] if m is not None]
        extent = scene_extent(sample, drawn, radius=radius)
        for c, (evaluation, variant) in enumerate(panels):
            ax = grid[r][c]
            label = evaluation.name if variant is None else variant_label(*variant)
            title = f"{label}: {_metric_text(evaluation, sample.sample_id, variant)}"
            if c == 0:
                title = f"{wrap_label(sample.sample_id)}\n{title}"
            draw_scene(ax, scenes[r][c], extent, title=title)
            panel_modes = modes[r][c]
            if panel_modes is None:
                ax.text(0.5, 0.5, "no prediction", transform=ax.transAxes, ha="center")
            else:
                draw_modes(ax, scenes[r][c], panel_modes[0], panel_modes[1], norm=norm)
    offroad = any(
        line.get_label() == OFFROAD_LABEL for ax in grid.ravel() for line in ax.get_lines()
    )
    handles = legend_handles(modes=True, offroad=offroad)
    # Two entries per panel column in a row of the legend, so that it fits under the panels.
    ncols = min(len(handles), 2 * cols, 4)
    fig.legend(handles=handles, loc="outside lower center", ncols=ncols, fontsize=8)
    fig.colorbar(
        ScalarMappable(norm=norm, cmap="viridis"),
        ax=grid.ravel().tolist(),
        shrink=min(0.8, 0.35 + 0.15 * rows),
        label="mode probability",
    )
    return fig


def plot_sample(sample: AgentSample, out: str | os.PathLike[str]) -> Figure:
    """Draw one sample (agent frame) to a new image file (format from its extension).

    Shows the drivable area, centrelines with direction arrows, the other agents' histories,
    the target's history and its ground-truth future (:mod:`ontrack.viz.drawing`), zoomed to
    the target's history and future, with a legend naming each of them.

    Raises:
        FileExistsError: ``out`` exists or another process is writing it (never overwritten).
    """
    from matplotlib.figure import Figure

    from ontrack.io import claim_output_file
    from ontrack.viz.drawing import draw_scene, legend_handles, wrap_label

    fig = Figure(figsize=(7, 7.6), dpi=110, layout="constrained")
    ax = fig.add_subplot()
    draw_scene(ax, sample)
    fig.suptitle(f"{wrap_label(sample.sample_id, 64)} (agent frame)", fontsize=9)
    handles = legend_handles()
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8)
    path = Path(out)
    with claim_output_file(path, what=f"--plot {path}") as publish:
        publish(lambda f: fig.savefig(f, format=path.suffix.lower().lstrip(".") or "png"))
    return fig
