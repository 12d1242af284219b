"""Attacked samples and batches: the whole scene bent by a warp of :mod:`ontrack.attack.warps`.

What is warped, and how (agent frame throughout; every field with ``x < border`` is unchanged):

- **Drivable area / road edges** (``AgentSample.area_edges``, ``AgentBatch.area``): every edge on
  which the warp bends straight lines (:func:`~ontrack.attack.warps.nonlinear_interval`) is cut
  into equal pieces of at most ``max_edge_length`` before its vertices are warped, so the warped
  boundary follows the bent road (a chord of a warped edge of length ``h`` lies within
  ``|f''| h^2 / 8``, about 2 mm at 0.5 m, of the exact warped curve). Edges where the warp is
  affine stay whole: an affine map keeps them exactly straight. The pseudo-normals are rebuilt
  from the warped pieces: at a vertex shared by two edges of the array (found by exact
  coordinates) from both warped neighbours, at an open end (a road-edge polyline's end, or an
  edge whose neighbour was cropped away) from the stored neighbour normal pushed through the
  warp's inverse-transpose Jacobian. Rings need not be closed and no ring order is assumed.
  ``max_edge_length=math.inf`` warps vertices only, like the paper's released code (long edges
  stay straight while the lanes bend: kept for comparison).
- **Centrelines**: every segment in the bent interval is cut to at most ``max_edge_length``
  (new points keep the yaw of the point that starts their segment), the points are warped and
  each yaw is pushed through the warp's Jacobian: the heading of the warped lane at that point.
- **Map polylines** (model input, already resampled every 0.5 m): points warped, unit directions
  pushed through the Jacobian and renormalised.
- **Agent histories**: positions warped; velocities and headings are the exact time derivative
  of the warped path by the chain rule (``v -> J(p) v``, heading vector likewise), so they stay
  as consistent with the warped positions as the recorded ones were with the recorded positions;
  the models' accelerations (finite differences of velocity) follow. Agents behind the border
  keep their recorded values bit for bit, and a power of 0 gives back the original sample.
- **Ground-truth future**: warped like every other point. It is a *plausible* future in the bent
  scene, not an observation: a car that drove the original road would follow the bent road
  roughly like this (the warp stretches steps by at most ``sqrt(1 + f'^2)``, < 5% for the
  paper's powers; it is not re-spaced unless ``speed_correction`` is on).
- **Speed correction** (off by default, as in the paper's released code; always on in the
  original benchmark, the ``s-attack`` protocol): the target's history is slowed down along
  its own path so that neither its recorded speed nor its step speed exceeds
  ``sqrt(mu g R_min)`` (:func:`~ontrack.attack.warps.speed_limit`), and its future is
  re-spaced along the warped path by the same factor (a slower car keeps driving slower). The
  factor is recorded per sample in ``extras["attack_speed_scale"]`` (1.0 when no correction
  was needed).

All of the above is the ``faithful`` protocol (the default). The ``paper`` protocol
(:class:`~ontrack.attack.AttackProtocol`) reproduces the released code's attacked inputs:
agent history positions, map polyline points and the area's vertices (never densified) move,
everything else (headings, velocities, polyline directions, ground truth, centrelines,
manoeuvre endpoints) is kept bit for bit, and there is no speed correction. The ``s-attack``
protocol (the original benchmark's) warps like the faithful one with the speed correction
always on.

Each attacked sample's ``extras`` also get ``attack_kind`` and ``attack_power``. ``origin`` and
``yaw`` are kept: world coordinates of an attacked sample are those of the bent scene.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import replace
from typing import Literal, NamedTuple

import numpy as np
import torch
from torch import Tensor

from ontrack.attack._fields import moving_fields, warp_area, warp_centerlines, warp_xy
from ontrack.attack._plans import (
    AreaPlan,
    CenterlinePlan,
    CenterlineSegments,
    EdgeTopology,
    WarpInputs,
    WarpProfiles,
)
from ontrack.attack._speed import speed_correct
from ontrack.attack.warps import (
    BORDER,
    KINDS,
    AttackProtocol,
    AttackVariant,
    protocol_powers,
    speed_limit,
)
from ontrack.data.batch import AgentBatch
from ontrack.data.samples import AgentSample, collate_samples

__all__ = [
    "AttackedBatch",
    "attack_batch",
    "attack_sample",
]

#: Seconds between history steps (10 Hz), for step speeds in the speed correction.
DEFAULT_DT = 0.1


class AttackedBatch(NamedTuple):
    """One attacked variant of a batch (unpacks as ``kind, power, batch``)."""

    kind: str
    power: float
    batch: AgentBatch

    @property
    def variant(self) -> AttackVariant:
        """The ``(kind, power)`` pair."""
        return AttackVariant(self.kind, self.power)


def _check_variants(variants: Iterable[AttackVariant | tuple[str, float]]) -> list[AttackVariant]:
    out = []
    for i, v in enumerate(variants):
        try:
            kind, power = v
        except (TypeError, ValueError) as error:
            raise ValueError(f"variants[{i}]: expected a (kind, power) pair, got {v!r}") from error
        if kind not in KINDS:
            raise ValueError(
                f"variants[{i}]: kind expected one of {', '.join(KINDS)}, got {kind!r}"
            )
        if (
            isinstance(power, bool)
            or not isinstance(power, int | float)
            or not math.isfinite(power)
        ):
            raise ValueError(f"variants[{i}]: power expected a finite number, got {power!r}")
        out.append(AttackVariant(str(kind), float(power)))
    return out


def _check_settings(border: float, max_edge_length: float, dt: float) -> None:
    if not (isinstance(border, int | float) and math.isfinite(border)):
        raise ValueError(f"border: expected a finite number, got {border!r}")
    if not (isinstance(max_edge_length, int | float) and max_edge_length > 0):
        raise ValueError(
            f"max_edge_length: expected a positive number (math.inf warps vertices only), "
            f"got {max_edge_length!r}"
        )
    if not (isinstance(dt, int | float) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")


def _check_protocol(
    protocol: AttackProtocol | str, speed_correction: bool | None
) -> tuple[AttackProtocol, bool]:
    """The protocol and whether the speed is corrected (None: the protocol's default)."""
    protocol_powers(protocol)  # a clear error for an unknown protocol
    how = AttackProtocol(protocol)
    if how is AttackProtocol.PAPER and speed_correction:
        raise ValueError("speed_correction: the paper protocol never corrects the speed")
    if how is AttackProtocol.S_ATTACK:
        if speed_correction is False:
            raise ValueError("speed_correction: the s-attack protocol always corrects the speed")
        return how, True
    return how, bool(speed_correction)


def attack_batch(
    batch: AgentBatch,
    variants: Iterable[AttackVariant | tuple[str, float]],
    *,
    border: float = BORDER,
    max_edge_length: float = 0.5,
    speed_correction: bool | None = None,
    dt: float = DEFAULT_DT,
    backend: Literal["auto", "numba", "torch"] = "auto",
    protocol: AttackProtocol | str = AttackProtocol.FAITHFUL,
) -> Iterator[AttackedBatch]:
    """Attacked copies of a batch, one per variant, vectorised over the batch.

    The edge neighbourhoods are found once per batch, the densification and the power-1 offset
    profiles once per warp kind (every warp is linear in its power); each variant then costs one
    pass over every field. Variants are produced lazily, in the order given (an evaluation loop
    holds one attacked batch at a time). The plans are built with numpy on the CPU whatever the
    batch's device; the torch path moves them to the device per variant.

    Each attacked sample's ``extras`` gain ``attack_kind``, ``attack_power`` and
    ``attack_speed_scale`` (1.0 unless the speed correction slowed the target down), ready to
    become columns of per-sample evaluation rows. Predictions made on an attacked batch are in
    the bent scene's agent frame (there is nothing to unwarp for scoring them on it).

    Args:
        batch: the batch (any device and floating dtype; agent frame).
        variants: ``(kind, power)`` pairs, e.g. :data:`~ontrack.attack.TABLE_II_VARIANTS` or
            :func:`~ontrack.attack.parse_variants`'s result.
        border: the warps' border, metres.
        max_edge_length: longest piece of a bent area edge or centreline segment, metres;
            ``math.inf`` warps vertices only (the paper's released code).
        speed_correction: slow each target down to the variant's feasibility limit (module
            docs); the factor is in each sample's ``extras["attack_speed_scale"]``. None: the
            protocol's default (on for ``s-attack``, which refuses False; off otherwise).
        dt: seconds between history steps, for step speeds.
        backend: ``"numba"`` (compiled kernels, CPU tensors only), ``"torch"`` (any device) or
            ``"auto"`` (numba for CPU batches); both give the same values up to rounding.
        protocol: what is warped (:class:`~ontrack.attack.AttackProtocol`); ``"paper"``
            warps vertices only whatever ``max_edge_length`` says.

    Yields:
        :class:`AttackedBatch` ``(kind, power, batch)``.

    Raises:
        ValueError: for an unknown kind, a non-finite power or border, a non-positive
            ``max_edge_length`` or ``dt``, an unknown protocol, the speed correction asked of
            the paper protocol or refused to the s-attack one (raised before anything is
            computed).
    """
    chosen = _check_variants(variants)
    _check_settings(border, max_edge_length, dt)
    how, speed_correction = _check_protocol(protocol, speed_correction)
    if how is AttackProtocol.PAPER:
        max_edge_length = math.inf
    on_cpu = batch.agent_position.device.type == "cpu"
    if backend not in ("auto", "numba", "torch"):
        raise ValueError(f"backend: expected 'auto', 'numba' or 'torch', got {backend!r}")
    if backend == "numba" and not on_cpu:
        raise ValueError("backend: 'numba' needs CPU tensors; use 'torch' (or 'auto') on GPU")
    use_numba = backend == "numba" or (backend == "auto" and on_cpu)
    return _attack_iter(
        batch, chosen, border, max_edge_length, speed_correction, float(dt), use_numba, how
    )


def _attack_iter(
    batch: AgentBatch,
    variants: list[AttackVariant],
    border: float,
    max_edge_length: float,
    speed_correction: bool,
    dt: float,
    use_numba: bool,
    protocol: AttackProtocol,
) -> Iterator[AttackedBatch]:
    topo = EdgeTopology.build(batch.area)
    segments = CenterlineSegments.build(batch.centerlines)
    inputs = WarpInputs.build(batch) if use_numba else None
    plans: dict[str, tuple[AreaPlan, CenterlinePlan, WarpProfiles | None]] = {}
    for kind, power in variants:
        if kind not in plans:
            area_plan = AreaPlan.build(topo, kind, border, max_edge_length)
            line_plan = CenterlinePlan.build(segments, kind, border, max_edge_length)
            profiles = (
                None
                if inputs is None
                else WarpProfiles.build(inputs, area_plan, line_plan, kind, border)
            )
            plans[kind] = (area_plan, line_plan, profiles)
        area_plan, line_plan, profiles = plans[kind]
        attacked = _attack_one(
            batch, topo, area_plan, line_plan, inputs, profiles, kind, power, border,
            speed_correction, dt,
        )  # fmt: skip
        if protocol is AttackProtocol.PAPER:
            attacked = _positions_only(batch, attacked)
        yield AttackedBatch(kind, power, attacked)


def _attack_one(
    batch: AgentBatch,
    topo: EdgeTopology,
    area_plan: AreaPlan,
    line_plan: CenterlinePlan,
    inputs: WarpInputs | None,
    profiles: WarpProfiles | None,
    kind: str,
    power: float,
    border: float,
    speed_correction: bool,
    dt: float,
) -> AgentBatch:
    if power == 0:
        # Nothing moves: an infinite border makes every field come back bit for bit (headings
        # and directions included, which would otherwise be recomputed through atan2).
        border = math.inf
    position, velocity, heading, ppos, pdir, future = moving_fields(
        batch, inputs, profiles, kind, power, border
    )
    valid = batch.agent_valid
    scale = torch.ones(batch.batch_size, dtype=torch.float64, device=valid.device)
    if speed_correction:
        position, velocity, heading, future, scale = speed_correct(
            position,
            velocity,
            heading,
            valid,
            future,
            batch.future_valid,
            speed_limit(kind, power, border),
            dt,
        )
    scales = scale.tolist()
    extras = []
    for i, e in enumerate(batch.extras or tuple({} for _ in range(batch.batch_size))):
        new = dict(e)
        new.update(attack_kind=kind, attack_power=float(power), attack_speed_scale=float(scales[i]))
        ends = new.get("maneuver_endpoints")
        if isinstance(ends, np.ndarray) and ends.ndim == 2 and ends.shape[1] == 2:
            new["maneuver_endpoints"] = warp_xy(torch.as_tensor(ends), kind, power, border).numpy()
        extras.append(new)
    return replace(
        batch,
        agent_position=position,
        agent_heading=heading,
        agent_velocity=velocity,
        polyline_position=ppos,
        polyline_direction=pdir,
        future=future,
        area=warp_area(batch.area, topo, area_plan, kind, power, border, profiles),
        centerlines=warp_centerlines(batch.centerlines, line_plan, kind, power, border, profiles),
        extras=tuple(extras),
    )


def _positions_only(original: AgentBatch, attacked: AgentBatch) -> AgentBatch:
    """The paper protocol: the attacked positions, everything else as recorded.

    Agent history positions, map polyline points and the drivable area (its vertices, which
    ``max_edge_length=inf`` moved without adding any) come from ``attacked``; headings,
    velocities, polyline directions, the future, the centrelines and the manoeuvre endpoints
    from ``original``, bit for bit.
    """
    extras = []
    for old, new in zip(original.extras or (), attacked.extras or (), strict=True):
        kept = dict(new)
        if "maneuver_endpoints" in old:
            kept["maneuver_endpoints"] = old["maneuver_endpoints"]
        extras.append(kept)
    return replace(
        attacked,
        agent_heading=original.agent_heading,
        agent_velocity=original.agent_velocity,
        polyline_direction=original.polyline_direction,
        future=original.future,
        centerlines=original.centerlines,
        extras=tuple(extras) if original.extras else attacked.extras,
    )


def _sample_from_batch(batch: AgentBatch, template: AgentSample) -> AgentSample:
    """The single sample of a one-sample batch, with the dtypes of ``template``."""

    def arr(t: Tensor, like: np.ndarray) -> np.ndarray:
        return t[0].detach().cpu().numpy().astype(like.dtype, copy=False)

    lines = batch.centerlines
    keep = lines.mask[0].cpu().numpy()
    return replace(
        template,
        agent_position=arr(batch.agent_position, template.agent_position),
        agent_heading=arr(batch.agent_heading, template.agent_heading),
        agent_velocity=arr(batch.agent_velocity, template.agent_velocity),
        polyline_position=arr(batch.polyline_position, template.polyline_position),
        polyline_direction=arr(batch.polyline_direction, template.polyline_direction),
        future=arr(batch.future, template.future),
        area_edges=batch.area.edge_arrays(0).astype(template.area_edges.dtype),
        centerline_points=lines.points[0]
        .cpu()
        .numpy()[keep]
        .astype(template.centerline_points.dtype),
        centerline_yaw=lines.yaw[0].cpu().numpy()[keep].astype(template.centerline_yaw.dtype),
        centerline_polyline=lines.polyline[0].cpu().numpy()[keep].astype(np.int64),
        extras=dict(batch.extras[0]),
    )


def attack_sample(
    sample: AgentSample,
    kind: str,
    power: float,
    *,
    border: float = BORDER,
    max_edge_length: float = 0.5,
    speed_correction: bool | None = None,
    dt: float = DEFAULT_DT,
    protocol: AttackProtocol | str = AttackProtocol.FAITHFUL,
) -> AgentSample:
    """An attacked copy of one sample (the per-sample form of :func:`attack_batch`).

    Computed in float64 and stored with the sample's own dtypes; see the module docs for what is
    warped and how.

    Args:
        sample: the sample (agent frame).
        kind: one of :data:`~ontrack.attack.KINDS`.
        power: the warp's power, metres.
        border: the warp's border, metres.
        max_edge_length: longest piece of a bent area edge or centreline segment, metres
            (``math.inf``: vertices only).
        speed_correction: slow the target down to the feasibility limit (None: the
            protocol's default, on for ``s-attack`` only).
        dt: seconds between history steps.
        protocol: what is warped (:class:`~ontrack.attack.AttackProtocol`).

    Returns:
        A new :class:`~ontrack.data.samples.AgentSample`; ``extras`` gains ``attack_kind``,
        ``attack_power`` and ``attack_speed_scale``.
    """
    batch = collate_samples([sample], dtype=torch.float64)
    (result,) = attack_batch(
        batch,
        [(kind, power)],
        border=border,
        max_edge_length=max_edge_length,
        speed_correction=speed_correction,
        dt=dt,
        protocol=protocol,
    )
    return _sample_from_batch(result.batch, sample)
