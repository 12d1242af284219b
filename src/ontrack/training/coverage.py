"""Manoeuvre coverage: how many of a target's feasible manoeuvres some predicted mode reaches.

The synthetic generator (:mod:`ontrack.data.synthetic`) records, for the target of every scene,
each feasible manoeuvre (keep lane; left / straight / right at an intersection) with the
endpoint the target would reach after the prediction horizon had it chosen that manoeuvre,
driving its own speed profile; sample extraction stores the endpoints in the agent frame
(``extras["maneuver_endpoints"]``, ``(K, 2)``).

A manoeuvre is *covered* when the final point of at least one predicted mode lies within
``threshold`` metres of its endpoint. The default threshold, 4 m, is twice the usual miss-rate
radius: at a 6 s horizon the endpoints of distinct manoeuvres of the generator's intersections lie
far apart (median 38 m, 10th percentile 20 m over 60 scenes; a turn ends on a perpendicular arm),
so a 4 m disc around one endpoint almost never contains another's (only a nearly stopped
target's manoeuvres end closer, down to ~3 m), while it forgives the longitudinal (speed) error
that dominates final-point errors at 6 s. The coverage is the fraction of all manoeuvres covered
(micro average over manoeuvres); ``multi`` restricts it to targets with at least two feasible
manoeuvres, where a single well-placed mode cannot score.

The states are sums, so the value after a distributed sync equals that of a single process.
Samples without endpoints (real data) are not counted.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric

__all__ = ["ManeuverCoverage", "maneuver_hits"]

#: Default coverage radius, metres (see the module docstring).
DEFAULT_COVERAGE_THRESHOLD = 4.0


def maneuver_hits(
    final_points: Tensor, endpoints: Tensor, threshold: float = DEFAULT_COVERAGE_THRESHOLD
) -> Tensor:
    """Which manoeuvres some mode reaches.

    Args:
        final_points: ``(M, 2)`` final predicted points of one sample's modes.
        endpoints: ``(K, 2)`` manoeuvre endpoints in the same frame.
        threshold: coverage radius, metres.

    Returns:
        ``(K,)`` bool.
    """
    if endpoints.numel() == 0:
        return torch.zeros(0, dtype=torch.bool, device=endpoints.device)
    dist = torch.cdist(endpoints.to(final_points.dtype), final_points)
    return (dist <= threshold).any(dim=-1)


def _endpoints(extra: Mapping[str, Any]) -> np.ndarray | None:
    value = extra.get("maneuver_endpoints")
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64).reshape(-1, 2)
    return arr if len(arr) else None


class ManeuverCoverage(Metric):
    """Fraction of feasible manoeuvres covered by some mode's final point (module docstring).

    Args:
        threshold: coverage radius, metres.

    ``update(pred, extras)`` takes ``(B, M, T, 2)`` predictions and the batch's ``extras``;
    ``compute()`` returns ``{"maneuver_coverage": ..., "maneuver_coverage_multi": ...,
    "maneuvers": ...}`` (coverage 0 where no manoeuvre was seen; ``maneuvers`` counts them).
    """

    covered: Tensor
    total: Tensor
    full_state_update = False
    higher_is_better = True
    is_differentiable = False

    def __init__(self, threshold: float = DEFAULT_COVERAGE_THRESHOLD) -> None:
        super().__init__()
        if not threshold > 0:
            raise ValueError(f"threshold: expected a positive number, got {threshold}")
        self.threshold = float(threshold)
        zeros = torch.zeros(2, dtype=torch.float64)
        self.add_state("covered", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("total", default=zeros.clone(), dist_reduce_fx="sum")

    def update(self, pred: Tensor, extras: Sequence[Mapping[str, Any]]) -> None:
        """Add a batch of predictions ``(B, M, T, 2)`` with their samples' extras."""
        if len(extras) != pred.shape[0]:
            raise ValueError(f"extras: expected {pred.shape[0]} entries, got {len(extras)}")
        final = pred.detach()[:, :, -1].to(torch.float64)
        covered = [0.0, 0.0]
        total = [0.0, 0.0]
        for i, extra in enumerate(extras):
            ends = _endpoints(extra)
            if ends is None:
                continue
            hits = maneuver_hits(
                final[i], torch.as_tensor(ends, device=final.device), self.threshold
            )
            n, k = float(hits.sum()), float(hits.numel())
            covered[0] += n
            total[0] += k
            if k >= 2:
                covered[1] += n
                total[1] += k
        self.covered += torch.tensor(covered, dtype=torch.float64, device=self.covered.device)
        self.total += torch.tensor(total, dtype=torch.float64, device=self.total.device)

    def compute(self) -> dict[str, Tensor]:
        """Coverage over all manoeuvres and over multi-manoeuvre targets.

        Also returns ``"maneuvers"``, the number of manoeuvres seen (all processes together).
        """
        value = self.covered / self.total.clamp_min(1)
        return {
            "maneuver_coverage": value[0],
            "maneuver_coverage_multi": value[1],
            "maneuvers": self.total[0],
        }

    def counts(self) -> dict[str, int]:
        """Manoeuvres behind each value."""
        return {
            "maneuver_coverage": int(self.total[0]),
            "maneuver_coverage_multi": int(self.total[1]),
        }
