"""Gaussian output heads and the likelihood / displacement terms of the models' own losses."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class GaussianHead(nn.Module):
    """Map tokens to per-step bivariate Gaussians ``(mu, sigma, rho)``.

    ``mu = position_scale * raw_mu`` (metres); ``sigma = softplus(raw) + min_scale`` (metres);
    ``rho = max_correlation * tanh(raw)`` when ``predict_correlation`` else exactly zero.

    Args:
        in_features: token width.
        steps_per_token: future steps decoded from one token (1 when there is a token per step,
            ``T`` when a whole trajectory is decoded from one mode token).
        hidden: hidden width of the two-layer MLP (0 = a single linear layer).
        predict_correlation: whether to predict ``rho``.
        position_scale: metres per unit of the raw mean.
        min_scale: lower bound on ``sigma``, metres.
        max_correlation: bound on ``|rho|``, < 1.
    """

    def __init__(
        self,
        in_features: int,
        steps_per_token: int = 1,
        hidden: int = 0,
        predict_correlation: bool = True,
        position_scale: float = 10.0,
        min_scale: float = 0.01,
        max_correlation: float = 0.95,
    ) -> None:
        super().__init__()
        if not 0.0 < max_correlation < 1.0:
            raise ValueError(f"max_correlation must be in (0, 1), got {max_correlation}")
        self.steps = steps_per_token
        self.params = 5 if predict_correlation else 4
        self.predict_correlation = predict_correlation
        self.position_scale = position_scale
        self.min_scale = min_scale
        self.max_correlation = max_correlation
        out = steps_per_token * self.params
        self.net: nn.Module
        if hidden > 0:
            self.net = nn.Sequential(
                nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, out)
            )
        else:
            self.net = nn.Linear(in_features, out)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Decode.

        Args:
            x: ``(..., D)`` tokens.

        Returns:
            ``mu (..., steps, 2)`` metres, ``sigma (..., steps, 2)`` metres > 0 and
            ``rho (..., steps)`` in ``(-1, 1)``; with ``steps_per_token == 1`` the ``steps`` axis
            is still present (size 1).
        """
        raw = self.net(x).reshape(*x.shape[:-1], self.steps, self.params)
        mu = raw[..., 0:2] * self.position_scale
        sigma = F.softplus(raw[..., 2:4]) + self.min_scale
        if self.predict_correlation:
            rho = self.max_correlation * torch.tanh(raw[..., 4])
        else:
            rho = torch.zeros_like(raw[..., 0])
        return mu, sigma, rho


def bivariate_nll(mean: Tensor, scale: Tensor, correlation: Tensor, target: Tensor) -> Tensor:
    """Negative log-likelihood of ``target`` under bivariate Gaussians.

    Args:
        mean: ``(..., 2)`` means, metres.
        scale: ``(..., 2)`` standard deviations, metres, > 0.
        correlation: ``(...)`` correlation in ``(-1, 1)``.
        target: ``(..., 2)`` observed positions (broadcast against ``mean``).

    Returns:
        ``(...)`` NLL in nats (per point, density over m^2).
    """
    d = (target - mean) / scale
    one_minus = 1.0 - correlation.square()
    quad = (d[..., 0].square() + d[..., 1].square() - 2.0 * correlation * d[..., 0] * d[..., 1]) / (
        2.0 * one_minus
    )
    log_norm = math.log(2.0 * math.pi) + scale.log().sum(dim=-1) + 0.5 * torch.log(one_minus)
    return log_norm + quad


def average_displacement(trajectories: Tensor, future: Tensor, valid: Tensor) -> Tensor:
    """Per-mode average displacement error over the valid steps.

    Args:
        trajectories: ``(B, M, T, 2)`` predictions, metres.
        future: ``(B, T, 2)`` ground truth, metres.
        valid: ``(B, T)`` bool.

    Returns:
        ``(B, M)`` ADE, metres (0 for samples without valid steps).
    """
    dist = (trajectories - future[:, None]).norm(dim=-1)
    w = valid[:, None].to(dist.dtype)
    ade: Tensor = (dist * w).sum(-1) / w.sum(-1).clamp_min(1.0)
    return ade


def final_displacement(trajectories: Tensor, future: Tensor, valid: Tensor) -> Tensor:
    """Per-mode displacement at the last valid step.

    Args:
        trajectories: ``(B, M, T, 2)`` predictions, metres.
        future: ``(B, T, 2)`` ground truth, metres.
        valid: ``(B, T)`` bool.

    Returns:
        ``(B, M)`` FDE, metres (0 for samples without valid steps).
    """
    steps = valid.shape[-1]
    index = torch.arange(steps, device=valid.device).expand_as(valid)
    last = torch.where(valid, index, torch.full_like(index, -1)).amax(dim=-1)
    has = last >= 0
    last = last.clamp_min(0)
    pred = trajectories.gather(
        2, last[:, None, None, None].expand(-1, trajectories.shape[1], 1, 2)
    ).squeeze(2)
    gt = future.gather(1, last[:, None, None].expand(-1, 1, 2))
    fde: Tensor = (pred - gt).norm(dim=-1) * has[:, None].to(pred.dtype)
    return fde
