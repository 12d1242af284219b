"""The loss-weight figure (the paper's Figure 4): metrics against the auxiliary weight alpha.

:func:`plot_curve` draws Offroad and minADE against the auxiliary weight ``alpha`` of the
checkpoint each evaluation scored (``settings.run_config``: ``aux.weights.alpha``, 0 for
``aux.type: none``), with the summaries' intervals; :func:`plot_seed_curve` the same across
training seeds (per alpha the mean over seeds with the Student-t interval across seeds). Both
write the file named by ``out`` (PNG, SVG or PDF by its extension) and return the figure.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ontrack.formats.evaluation.reading import Evaluation, EvaluationFormatError
from ontrack.scoring.stats import bootstrap_mean, seed_interval
from ontrack.viz.files import check_out, save_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["alpha_of", "plot_curve", "plot_seed_curve"]


def alpha_of(evaluation: Evaluation) -> float:
    """The auxiliary weight ``alpha`` of the checkpoint an evaluation scored (0 without aux).

    Raises:
        EvaluationFormatError: if the summary has no ``settings.run_config`` with an ``aux``
            section.
    """
    config = evaluation.settings.run_config
    aux = config.get("aux") if config is not None else None
    if not isinstance(aux, dict):
        raise EvaluationFormatError(
            f"{evaluation.path}/summary.json: settings.run_config.aux is missing (the curve "
            "needs the training configuration of an evaluated checkpoint)"
        )
    if aux.get("type", "none") == "none":
        return 0.0
    weights = aux.get("weights")
    if not isinstance(weights, dict) or not isinstance(weights.get("alpha"), int | float):
        raise EvaluationFormatError(
            f"{evaluation.path}/summary.json: settings.run_config.aux.weights.alpha is missing"
        )
    return float(weights["alpha"])


def _interval(evaluation: Evaluation, metric: str) -> tuple[float, float, float]:
    entry = None if evaluation.summary is None else evaluation.summary.metrics.get(metric)
    if entry is not None:
        return float(entry.estimate), float(entry.low), float(entry.high)
    iv = bootstrap_mean(evaluation.values(metric)[evaluation.original])
    return iv.estimate, iv.low, iv.high


def plot_curve(
    evaluations: Sequence[Evaluation],
    out: str | os.PathLike[str],
    *,
    metrics: Sequence[tuple[str, str]] = (("offroad", "Offroad"), ("min_ade", "minADE (m)")),
    title: str | None = None,
) -> Figure:
    """Metrics against the auxiliary weight alpha, with the summaries' intervals.

    Args:
        evaluations: evaluations of checkpoints trained with different alphas.
        out: new ``.png``, ``.svg`` or ``.pdf`` file.
        metrics: ``(metric, axis label)`` of each panel.
        title: figure title.

    Returns:
        The figure (one axes per metric; one error bar per evaluation).

    Raises:
        EvaluationFormatError: if an evaluation does not say its alpha (:func:`alpha_of`).
    """
    path = check_out(out)
    if not evaluations:
        raise ValueError("plot curve: expected at least one evaluation directory")
    points = [(alpha_of(e), {m: _interval(e, m) for m, _ in metrics}) for e in evaluations]
    fig = _draw_curve(points, metrics, "95% interval")
    fig.suptitle(title or f"Loss-weight study ({len(points)} evaluations)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    return fig


def plot_seed_curve(
    groups: Sequence[Sequence[Evaluation]],
    out: str | os.PathLike[str],
    *,
    metrics: Sequence[tuple[str, str]] = (("offroad", "Offroad"), ("min_ade", "minADE (m)")),
    title: str | None = None,
) -> Figure:
    """Metrics against alpha across training seeds: per alpha, the mean over seeds.

    Args:
        groups: per alpha, the evaluations of its training seeds (one each).
        out: new ``.png``, ``.svg`` or ``.pdf`` file.
        metrics: ``(metric, axis label)`` of each panel.
        title: figure title.

    Returns:
        The figure: per alpha the mean over seeds of each seed's mean (original scenes), with
        the Student-t 95% interval across seeds (:func:`~ontrack.scoring.stats.seed_interval`).

    Raises:
        EvaluationFormatError: if an evaluation does not say its alpha, or the seeds of one
            group were trained with different alphas.
        ValueError: for no group or an empty one.
    """
    path = check_out(out)
    if not groups or not all(groups):
        raise ValueError("plot curve: expected at least one group of evaluations, none empty")
    points = []
    for group in groups:
        alphas = {alpha_of(e) for e in group}
        if len(alphas) != 1:
            raise EvaluationFormatError(
                f"{', '.join(str(e.path) for e in group)}: one curve point, several alphas "
                f"({sorted(alphas)})"
            )
        values = {}
        for metric, _ in metrics:
            iv = seed_interval([_finite_mean(e.values(metric)[e.original]) for e in group])
            values[metric] = (iv.estimate, iv.low, iv.high)
        points.append((alphas.pop(), values))
    seeds = sorted({len(g) for g in groups})
    fig = _draw_curve(points, metrics, "95% interval across seeds")
    label = "/".join(str(n) for n in seeds)
    fig.suptitle(title or f"Loss-weight study ({label} seeds per alpha)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    return fig


def _finite_mean(values: NDArray[np.float64]) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else math.nan


def _draw_curve(
    points: Sequence[tuple[float, dict[str, tuple[float, float, float]]]],
    metrics: Sequence[tuple[str, str]],
    label: str,
) -> Figure:
    """One panel per metric: estimate and interval (``(estimate, low, high)``) against alpha."""
    from matplotlib.figure import Figure

    ordered = sorted(points, key=lambda p: p[0])
    alphas = np.array([a for a, _ in ordered])
    fig = Figure(figsize=(4.2 * len(metrics), 3.4), dpi=110)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, (metric, axis_label) in zip(axes, metrics, strict=True):
        stats = np.array([values[metric] for _, values in ordered])
        est, low, high = stats[:, 0], stats[:, 1], stats[:, 2]
        ax.errorbar(
            alphas,
            est,
            yerr=[est - low, high - est],
            fmt="o-",
            capsize=3,
            color="tab:blue",
            label=label,
        )
        base = alphas == 0
        if base.any():
            ax.plot(alphas[base], est[base], "s", color="tab:red", ms=7, label="no aux loss")
        positive = alphas[alphas > 0]
        if len(positive):
            ax.set_xscale("symlog", linthresh=float(positive.min()))
        ticks = sorted(set(alphas.tolist()))
        ax.set_xticks(ticks, [f"{a:g}" for a in ticks])
        ax.minorticks_off()
        ax.set_xlabel("alpha (auxiliary loss weight)")
        ax.set_ylabel(axis_label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig
