"""The speed correction of attacked targets: slowed down along their own path to a speed limit."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from ontrack.geometry.frames import wrap_angle


def _retime(path: Tensor, valid: Tensor, scale: Tensor, extra: Sequence[Tensor]) -> list[Tensor]:
    """Move points along their own path so that every arc length from the first is scaled.

    Args:
        path: ``(B, K, 2)`` points, the first (``k = 0``) valid; the path joins the valid ones in
            order (invalid points repeat the previous valid one and are left as they were).
        valid: ``(B, K)``.
        scale: ``(B,)`` factors in (0, 1].
        extra: ``(B, K, D)`` per-point quantities interpolated like the positions.

    Returns:
        ``[path, *extra]`` at the re-timed points (invalid entries unchanged).
    """
    b, k = valid.shape
    steps = torch.arange(k, device=path.device).expand(b, k)
    last_valid = torch.cummax(torch.where(valid, steps, torch.zeros_like(steps)), 1).values
    filled = path.gather(1, last_valid[..., None].expand(-1, -1, 2))
    seg = torch.linalg.vector_norm(filled[:, 1:] - filled[:, :-1], dim=-1)
    arc = torch.cat([torch.zeros_like(seg[:, :1]), torch.cumsum(seg, 1)], 1)
    target = arc * scale[:, None]
    i = (torch.searchsorted(arc.contiguous(), target.contiguous(), right=True) - 1).clamp(0, k - 1)
    i1 = (i + 1).clamp_max(k - 1)
    a0, a1 = arc.gather(1, i), arc.gather(1, i1)
    frac = torch.where(a1 > a0, (target - a0) / (a1 - a0).clamp_min(1e-30), 0.0)[..., None]

    def interp(values: Tensor) -> Tensor:
        v = values.gather(1, last_valid[..., None].expand(-1, -1, values.shape[-1]))
        v0 = v.gather(1, i[..., None].expand(-1, -1, v.shape[-1]))
        v1 = v.gather(1, i1[..., None].expand(-1, -1, v.shape[-1]))
        out = v0 + frac * (v1 - v0)
        return torch.where(valid[..., None], out, values)

    return [interp(path), *(interp(x) for x in extra)]


def speed_correct(
    position: Tensor,
    velocity: Tensor,
    heading: Tensor,
    valid: Tensor,
    future: Tensor,
    future_valid: Tensor,
    limit: float,
    dt: float,
    scale_steps: int | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Slow the targets (agent 0) down to ``limit`` m/s; returns the new fields and the scales.

    The scale is taken over the last ``scale_steps`` history steps (all when None: a sample's
    history window) and applied to the whole history given (a scene track's full past): a
    step of the window moves exactly as it would with the window alone.
    """
    hist, vel, head, hv = position[:, 0], velocity[:, 0], heading[:, 0], valid[:, 0]
    first = 0 if scale_steps is None else max(hist.shape[1] - scale_steps, 0)
    w_hist, w_valid = hist[:, first:], hv[:, first:]
    speed = torch.where(w_valid, torch.linalg.vector_norm(vel[:, first:], dim=-1), 0.0)
    both = w_valid[:, 1:] & w_valid[:, :-1]
    step = torch.linalg.vector_norm(w_hist[:, 1:] - w_hist[:, :-1], dim=-1) / dt
    fastest = speed.amax(1)
    if step.shape[1]:
        fastest = torch.maximum(fastest, torch.where(both, step, 0.0).amax(1))
    scale = torch.where(
        hv[:, -1] & (fastest > limit), limit / fastest.clamp_min(1e-30), torch.ones_like(fastest)
    )
    if not bool((scale < 1).any()):
        return position, velocity, heading, future, scale
    # History from the current step backwards, so that the current position stays put.

    def back(t: Tensor) -> Tensor:
        return torch.flip(t, dims=[1])

    unit = torch.stack([torch.cos(head), torch.sin(head)], -1)
    new_hist, new_vel, new_unit = _retime(back(hist), back(hv), scale, [back(vel), back(unit)])
    new_vel = new_vel * scale[:, None, None]
    new_head = torch.atan2(new_unit[..., 1], new_unit[..., 0])
    new_head = torch.where(back(hv), wrap_angle(new_head), back(head))
    sel = (scale < 1)[:, None]
    position = position.clone()
    velocity = velocity.clone()
    heading = heading.clone()
    position[:, 0] = torch.where(sel[..., None], back(new_hist), hist)
    velocity[:, 0] = torch.where(sel[..., None], back(new_vel), vel)
    heading[:, 0] = torch.where(sel, back(new_head), head)
    # The future, from the current position (k = 0) along the warped path.
    start = torch.zeros_like(future[:, :1])
    path = torch.cat([start, future], 1)
    pvalid = torch.cat([torch.ones_like(future_valid[:, :1]), future_valid], 1)
    (new_future,) = _retime(path, pvalid, scale, [])
    future = torch.where(sel[..., None], new_future[:, 1:], future)
    return position, velocity, heading, future, scale
