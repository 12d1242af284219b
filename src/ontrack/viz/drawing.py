"""Drawing one agent-centric sample with matplotlib: the primitives every figure uses.

All functions draw in the agent frame of an :class:`~ontrack.data.samples.AgentSample`
(metres, origin at the target's current position, +x along its heading) onto a matplotlib
``Axes`` the caller owns; they import matplotlib lazily and never choose a backend (figures are
saved with ``Figure.savefig``). ``data inspect --plot`` and ``ontrack plot`` both draw with them.
The map-level primitives (:func:`fill_area`, :func:`draw_lanes`, :func:`draw_mode_lines`,
:func:`outside_area`) take map tensors of one scene instead of a sample, for figures of batches
made without samples (the quick start's, :mod:`ontrack.viz.quickstart`).

Off-road is tested with the exact signed distance of :mod:`ontrack.maps.queries` on the sample's
own cropped drivable area: a point is drawn as off-road when it lies outside the area (signed
distance > 0; the Offroad *metric* also charges the 0.5 m margin inside the edge).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray

from ontrack.data.samples import AgentSample, collate_samples
from ontrack.maps import OrientedBoundary

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap, Normalize

__all__ = [
    "content_extent",
    "draw_centerlines",
    "draw_drivable_area",
    "draw_lanes",
    "draw_mode_lines",
    "draw_modes",
    "draw_other_agents",
    "draw_scene",
    "draw_target",
    "fill_area",
    "legend_handles",
    "outside_area",
    "outside_drivable_area",
    "scene_extent",
    "wrap_label",
]

#: Colours of the scene elements (one place, so all figures look alike).
AREA_FILL = "#e4e4e4"
AREA_EDGE = "0.35"
LANE = "#4a78b5"
HISTORY = "tab:orange"
GROUND_TRUTH = "black"
OTHER_AGENTS = "0.55"
OFFROAD = "crimson"
#: The colour of the modes' legend entry (the middle of the probability colour map).
MODE_SWATCH = "#21918c"
#: Where :func:`wrap_label` prefers to break a sample id, best first.
_BREAKS = ("/", "@:", "_-")
#: Legend label of the off-road marks (:func:`draw_modes`).
OFFROAD_LABEL = "off-road point"

Extent = tuple[float, float, float, float]

#: Metres :func:`scene_extent` leaves around the content (history, future, modes).
CONTENT_MARGIN = 5.0
#: Smallest side of a :func:`scene_extent` window, metres (a parked target still shows its lane).
MIN_EXTENT = 20.0


def scene_extent(
    sample: AgentSample,
    extra_points: Sequence[NDArray[np.floating[Any]]] = (),
    *,
    margin: float = CONTENT_MARGIN,
    min_size: float = MIN_EXTENT,
    radius: float | None = None,
) -> Extent:
    """A square window ``(x0, x1, y0, y1)`` around what a figure of the sample must show.

    The window spans the target's history, its ground-truth future, its current position and
    ``extra_points`` (e.g. the predicted modes) plus ``margin`` on every side, and is at least
    ``min_size`` wide; the map and the other agents are drawn only where they fall inside it.

    Args:
        sample: the sample.
        extra_points: arrays ``(..., 2)`` (agent frame, metres) that must be visible; NaN
            entries are ignored.
        margin: metres added on every side of the content.
        min_size: smallest side, metres.
        radius: instead, the window of half-side ``radius`` metres centred on the target's
            current position (the agent-frame origin), whatever the content.

    Raises:
        ValueError: for a ``radius`` that is not a positive number.
    """
    if radius is not None:
        if not radius > 0 or not np.isfinite(radius):
            raise ValueError(f"--radius: expected a positive number of metres, got {radius}")
        return (-radius, radius, -radius, radius)
    parts = [
        sample.agent_position[0][sample.agent_valid[0]],
        sample.future[sample.future_valid],
        *extra_points,
    ]
    return content_extent(parts, margin=margin, min_size=min_size)


def content_extent(
    points: Sequence[NDArray[np.floating[Any]]],
    *,
    margin: float = CONTENT_MARGIN,
    min_size: float = MIN_EXTENT,
) -> Extent:
    """The square window ``(x0, x1, y0, y1)`` around the origin and ``points``, plus ``margin``.

    Args:
        points: arrays ``(..., 2)``, metres; NaN entries are ignored.
        margin: metres added on every side.
        min_size: smallest side, metres.
    """
    parts = [np.zeros((1, 2)), *(np.asarray(p, np.float64).reshape(-1, 2) for p in points)]
    pts = np.concatenate(parts)
    pts = pts[np.isfinite(pts).all(1)]
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    centre = (lo + hi) / 2
    half = max(float((hi - lo).max()), min_size) / 2
    return (centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half)


def outside_area(area: OrientedBoundary, points: NDArray[np.floating[Any]]) -> NDArray[np.bool_]:
    """Which points ``(..., 2)`` lie outside a boundary of one scene (same frame, metres).

    Args:
        area: a drivable area or road edges of batch size 1.
        points: the points.

    Returns:
        ``(...)`` bool; all False when the scene has no edge (nothing to test).
    """
    pts = np.asarray(points, np.float64)
    if pts.size == 0 or not bool(area.has_edges.any()):
        return np.zeros(pts.shape[:-1], dtype=bool)
    from ontrack.maps.queries import signed_distance

    flat = torch.from_numpy(pts.reshape(1, -1, 2))
    finite = torch.isfinite(flat).all(-1)
    with torch.no_grad():
        d, valid = signed_distance(
            torch.nan_to_num(flat), area.to(dtype=torch.float64), mask=finite, return_valid=True
        )
    out = (valid & (d > 0)).numpy().reshape(pts.shape[:-1])
    return np.asarray(out, dtype=bool)


def outside_drivable_area(
    sample: AgentSample, points: NDArray[np.floating[Any]]
) -> NDArray[np.bool_]:
    """Which points ``(..., 2)`` (agent frame) lie outside the sample's drivable area.

    Returns:
        ``(...)`` bool; all False when the sample has no drivable area (nothing to test).
    """
    if len(sample.area_edges) == 0:
        return np.zeros(np.shape(points)[:-1], dtype=bool)
    return outside_area(collate_samples([sample], dtype=torch.float64).area, points)


def fill_area(ax: Axes, area: OrientedBoundary, extent: Extent, *, cells: int = 320) -> None:
    """Fill a boundary of one scene inside ``extent`` and draw its edges.

    The fill is the zero level set of the exact signed distance sampled on a ``cells`` x
    ``cells`` grid (holes and overlapping crops come out right without rebuilding rings).
    """
    if not bool(area.has_edges.any()):
        return
    from matplotlib.collections import LineCollection

    x0, x1, y0, y1 = extent
    gx, gy = np.meshgrid(np.linspace(x0, x1, cells), np.linspace(y0, y1, cells))
    outside = outside_area(area, np.stack([gx, gy], -1))
    ax.contourf(gx, gy, (~outside).astype(float), levels=[0.5, 1.5], colors=[AREA_FILL], zorder=0)
    starts, ends = area.scene_edges(0)
    segments = list(np.stack([starts, ends], 1))
    ax.add_collection(LineCollection(segments, colors=AREA_EDGE, linewidths=0.8, zorder=1))


def draw_drivable_area(ax: Axes, sample: AgentSample, extent: Extent, *, cells: int = 320) -> None:
    """Fill the sample's drivable area inside ``extent`` and draw its edges (:func:`fill_area`)."""
    if len(sample.area_edges) == 0:
        return
    fill_area(ax, collate_samples([sample], dtype=torch.float64).area, extent, cells=cells)


def draw_lanes(
    ax: Axes,
    points: NDArray[np.floating[Any]],
    yaw: NDArray[np.floating[Any]],
    polyline: NDArray[np.integer[Any]],
    extent: Extent | None = None,
    *,
    arrows: int = 60,
) -> None:
    """Centrelines with arrows in their traffic direction (about ``arrows`` in view).

    Args:
        ax: the axes.
        points: ``(C, 2)`` centreline points, metres.
        yaw: ``(C,)`` traffic direction at each point, radians.
        polyline: ``(C,)`` polyline index of each point (points of one line are contiguous).
        extent: the window the arrows are spread over (all points when None).
        arrows: about how many arrows to draw.
    """
    from matplotlib.collections import LineCollection

    pts = np.asarray(points, np.float64)
    if len(pts) == 0:
        return
    # one collection for all lines (a Line2D per centreline took 0.2 s a panel at 190 lines)
    lines = np.split(pts, np.flatnonzero(np.diff(np.asarray(polyline))) + 1)
    ax.add_collection(LineCollection(lines, colors=LANE, linewidths=0.6, alpha=0.5, zorder=2))
    view = np.ones(len(pts), dtype=bool)
    if extent is not None:
        x0, x1, y0, y1 = extent
        view = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    shown = np.flatnonzero(view)
    if len(shown) == 0:
        return
    shown = shown[:: max(1, len(shown) // arrows)]
    ax.quiver(
        pts[shown, 0],
        pts[shown, 1],
        np.cos(yaw[shown]),
        np.sin(yaw[shown]),
        color=LANE,
        alpha=0.7,
        angles="xy",
        scale_units="width",
        scale=40,
        width=0.004,
        headwidth=4,
        zorder=2,
    )


def draw_centerlines(
    ax: Axes, sample: AgentSample, extent: Extent | None = None, *, arrows: int = 60
) -> None:
    """The sample's centrelines with arrows in their traffic direction (:func:`draw_lanes`)."""
    draw_lanes(
        ax,
        sample.centerline_points,
        sample.centerline_yaw,
        sample.centerline_polyline,
        extent,
        arrows=arrows,
    )


def draw_other_agents(ax: Axes, sample: AgentSample) -> None:
    """The other agents' histories, each ending in a dot at its current position."""
    for a in range(1, len(sample.agent_valid)):
        v = sample.agent_valid[a]
        if v.any():
            track = sample.agent_position[a, v]
            ax.plot(track[:, 0], track[:, 1], color=OTHER_AGENTS, lw=1.0, zorder=3)
            ax.plot(*track[-1], "o", color=OTHER_AGENTS, ms=2.5, zorder=3)


def draw_target(ax: Axes, sample: AgentSample) -> None:
    """The target's history, its ground-truth future and its current position (star)."""
    hist = sample.agent_position[0][sample.agent_valid[0]]
    ax.plot(hist[:, 0], hist[:, 1], color=HISTORY, lw=2.2, label="target history", zorder=6)
    fut = sample.future[sample.future_valid]
    ax.plot(
        fut[:, 0],
        fut[:, 1],
        color=GROUND_TRUTH,
        lw=2.2,
        ls="--",
        label="target future (ground truth)",
        zorder=6,
    )
    ax.plot(0, 0, "*", color="black", ms=9, zorder=7)


def draw_scene(
    ax: Axes, sample: AgentSample, extent: Extent | None = None, *, title: str | None = None
) -> Extent:
    """Drivable area, centrelines, other agents and the target, framed to ``extent``.

    Args:
        ax: the axes to draw on.
        sample: the sample.
        extent: the window; :func:`scene_extent` of the sample when None.
        title: axes title (none when None).

    Returns:
        The window drawn.
    """
    window = extent if extent is not None else scene_extent(sample)
    draw_drivable_area(ax, sample, window)
    draw_centerlines(ax, sample, window)
    draw_other_agents(ax, sample)
    draw_target(ax, sample)
    ax.set_xlim(window[0], window[1])
    ax.set_ylim(window[2], window[3])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=7, labelpad=1)
    ax.set_ylabel("y [m]", fontsize=7, labelpad=1)
    if title is not None:
        ax.set_title(title, fontsize=8)
    return window


def draw_modes(
    ax: Axes,
    sample: AgentSample,
    trajectories: NDArray[np.floating[Any]],
    probabilities: NDArray[np.floating[Any]],
    *,
    cmap: Colormap | str = "viridis",
    norm: Normalize | None = None,
) -> list[Any]:
    """Every predicted mode, coloured by its probability, with its off-road points marked.

    Args:
        ax: the axes.
        sample: the sample the modes predict (its drivable area marks off-road points).
        trajectories: ``(M, T, 2)`` modes in the agent frame, metres.
        probabilities: ``(M,)`` mode probabilities.
        cmap: colour map of the probabilities.
        norm: probability -> [0, 1] (``Normalize(0, max probability)`` when None).

    Returns:
        The ``M`` mode lines (the most probable drawn on top).
    """
    import matplotlib as mpl

    traj = np.asarray(trajectories, np.float64)
    prob = np.asarray(probabilities, np.float64)
    colormap = mpl.colormaps[cmap] if isinstance(cmap, str) else cmap
    scale = norm if norm is not None else mpl.colors.Normalize(0.0, float(np.nanmax(prob)) or 1.0)
    order = np.argsort(prob)  # least probable first, so the likely modes stay visible
    colours = [colormap(scale(prob[m])) for m in order]
    return draw_mode_lines(ax, traj[order], colours, outside_drivable_area(sample, traj[order]))


def draw_mode_lines(
    ax: Axes,
    trajectories: NDArray[np.floating[Any]],
    colours: Sequence[Any],
    offroad: NDArray[np.bool_],
) -> list[Any]:
    """Modes as lines ending in a dot, in the order given, with their off-road points marked.

    Args:
        ax: the axes.
        trajectories: ``(M, T, 2)`` modes, metres (the last one is drawn on top).
        colours: ``M`` matplotlib colours.
        offroad: ``(M, T)`` True where a point lies outside the drivable area (a red cross).

    Returns:
        The ``M`` mode lines.
    """
    traj = np.asarray(trajectories, np.float64)
    lines = []
    for m, colour in enumerate(colours):
        (line,) = ax.plot(traj[m, :, 0], traj[m, :, 1], color=colour, lw=1.6, zorder=4)
        ax.plot(*traj[m, -1], "o", color=colour, ms=3.5, zorder=4)
        lines.append(line)
    if offroad.any():
        ax.plot(
            traj[offroad][:, 0],
            traj[offroad][:, 1],
            "x",
            color=OFFROAD,
            ms=3.5,
            mew=0.9,
            alpha=0.9,
            zorder=3.5,  # under the mode lines: the marks flag points, the colours stay visible
            label=OFFROAD_LABEL,
        )
    return lines


def legend_handles(
    *,
    modes: bool = False,
    offroad: bool = False,
    agents: bool = True,
    mode_label: str = "predicted modes (colour: probability)",
) -> list[Any]:
    """Proxy artists naming every element a scene figure draws, in the figures' colours.

    Args:
        modes: add the predicted modes (``mode_label``).
        offroad: add the off-road marks of the modes' points.
        agents: include the target's history and the other agents (figures without them,
            like the quick start's, leave them out).
        mode_label: the modes' entry.

    Returns:
        Matplotlib artists with their labels (pass them as ``handles=`` of a legend): drivable
        area, centrelines (direction arrows), target history, target future (ground truth),
        other agents, then the modes and the off-road points when asked.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [
        Patch(facecolor=AREA_FILL, edgecolor=AREA_EDGE, lw=0.8, label="drivable area"),
        Line2D([], [], color=LANE, lw=0.8, marker=">", ms=4, label="centrelines (direction)"),
        Line2D([], [], color=HISTORY, lw=2.2, label="target history"),
        Line2D([], [], color=GROUND_TRUTH, lw=2.2, ls="--", label="target future (ground truth)"),
        Line2D([], [], color=OTHER_AGENTS, lw=1.0, marker="o", ms=2.5, label="other agents"),
    ]
    if not agents:
        del handles[4], handles[2]
    if modes:
        handles.append(
            Line2D(
                [],
                [],
                color=MODE_SWATCH,
                lw=1.6,
                marker="o",
                ms=3.5,
                markevery=[-1],
                label=mode_label,
            )
        )
    if offroad:
        handles.append(
            Line2D([], [], color=OFFROAD, ls="none", marker="x", ms=3.5, label=OFFROAD_LABEL)
        )
    return handles


def wrap_label(text: str, width: int = 48) -> str:
    """``text`` in lines of at most ``width`` characters, every character kept (ids stay whole).

    A line breaks after the last ``/`` in its second half, else after an ``@`` or ``:``, else
    after a ``_`` or ``-``, else at ``width``; joining the lines gives ``text`` back, so the end
    of a sample id (``@30`` vs ``@40``) is always shown.

    Raises:
        ValueError: for a width below 2.
    """
    if width < 2:
        raise ValueError(f"width: expected at least 2 characters, got {width}")
    lines = []
    rest = text
    while len(rest) > width:
        cut = width
        for separators in _BREAKS:
            at = max(rest.rfind(c, width // 2, width) for c in separators)
            if at >= 0:
                cut = at + 1
                break
        lines.append(rest[:cut])
        rest = rest[cut:]
    lines.append(rest)
    return "\n".join(lines)
