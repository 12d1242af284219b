"""Offroad loss: keep every predicted mode inside the drivable area."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from ontrack._validation import check_prediction, check_same_batch, to_map_dtype
from ontrack.geometry import hinge_sums
from ontrack.losses.config import PAPER_MARGINS
from ontrack.losses.reduction import Reduction, check_reduction, reduce
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.queries import signed_distance


class OffroadTerms(NamedTuple):
    """Per-point pieces of the offroad loss.

    Attributes:
        signed_distance: ``(B, M, T)`` signed distance of each predicted point (negative inside).
        penalty: ``(B, M, T)`` ``max(phi + margin, 0)``; 0 where not valid.
        valid: ``(B, M, T)`` points that count (valid input and a scene with a drivable area).
        scene_valid: ``(B,)`` scenes that have a drivable area.
    """

    signed_distance: Tensor
    penalty: Tensor
    valid: Tensor
    scene_valid: Tensor


def _check_inputs(
    pred: Tensor, area: OrientedBoundary, margin: float, valid: Tensor | None
) -> tuple[Tensor, Tensor]:
    """Validate the offroad arguments; return ``pred`` in the map's dtype and the mask.

    float16 / bfloat16 predictions (mixed precision) are cast to the map's dtype, see
    :func:`ontrack._validation.to_map_dtype`.
    """
    pred, mask = check_prediction(pred, valid)
    check_same_batch("pred", pred, area.batch_size, "the drivable area")
    if not margin >= 0:
        raise ValueError(f"margin: expected a non-negative number of metres, got {margin}")
    return to_map_dtype("pred", pred, area.dtype, "the map"), mask


def offroad_terms(
    pred: Tensor,
    area: OrientedBoundary,
    margin: float = PAPER_MARGINS.offroad_margin,
    *,
    valid: Tensor | None = None,
) -> OffroadTerms:
    """Per-point offroad penalties, see :func:`offroad_loss`."""
    pred, mask = _check_inputs(pred, area, margin, valid)
    return _terms(pred, area, margin, mask)


def _terms(pred: Tensor, area: OrientedBoundary, margin: float, mask: Tensor) -> OffroadTerms:
    distance, found = signed_distance(pred, area, mask=mask, return_valid=True)
    penalty = torch.where(found, torch.relu(distance + margin), 0.0)
    return OffroadTerms(distance, penalty, found, area.has_edges)


def offroad_loss(
    pred: Tensor,
    area: OrientedBoundary,
    margin: float = PAPER_MARGINS.offroad_margin,
    *,
    valid: Tensor | None = None,
    reduction: Reduction = "none",
) -> Tensor:
    """Offroad loss of every predicted mode.

    ``sum over t of max(phi(y_t) + margin, 0)`` with ``phi`` the signed distance to the drivable
    area (negative inside): 0 for a mode that stays at least ``margin`` metres inside the area,
    growing linearly (gradient = outward normal) as it leaves. Units: metre-steps.

    Args:
        pred: ``(B, M, T, 2)`` predicted positions, same frame and dtype as ``area`` (or
            float16 / bfloat16, computed in the map's dtype: mixed precision).
        area: :class:`~ontrack.DrivableArea` (or :class:`~ontrack.RoadEdges`) of ``B`` scenes.
        margin: buffer in metres that a point must keep from the boundary.
        valid: optional boolean mask broadcastable to ``(B, M, T)`` (invalid modes / steps).
        reduction: ``"none"`` -> ``(B, M)``; ``"sum"``; ``"mean"`` over modes that have at least
            one valid point in a scene with a drivable area (the paper's mean over modes, then
            over the batch).

    Returns:
        The loss. A scene without drivable area contributes 0 and is left out of the mean.
    """
    check_reduction(reduction)
    per_mode, mode_valid = offroad_per_mode(pred, area, margin, valid=valid)
    return reduce(per_mode, mode_valid, reduction)


def offroad_per_mode(
    pred: Tensor,
    area: OrientedBoundary,
    margin: float = PAPER_MARGINS.offroad_margin,
    *,
    valid: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """The offroad loss per mode and which modes count: the one path of every offroad value.

    The hinge sums of :func:`ontrack.geometry.hinge_sums`: on the numba (CPU) and triton (CUDA)
    backends the search, signed distance, hinge and sum over time run in one fused kernel
    (gradient kept); on the torch backend the per-point terms are summed over time.

    Returns:
        ``(B, M)`` loss per mode (0 where not valid) and ``(B, M)`` validity: the mode has a
        valid point in a scene with a drivable area.
    """
    pred, mask = _check_inputs(pred, area, margin, valid)
    return checked_offroad_per_mode(pred, mask, area, margin)


def checked_offroad_per_mode(
    pred: Tensor, mask: Tensor, area: OrientedBoundary, margin: float
) -> tuple[Tensor, Tensor]:
    """:func:`offroad_per_mode` of inputs already checked.

    ``pred`` is in the map's dtype and ``mask`` its ``(B, M, T)`` validity (the combined objective
    checks the predictions once for its terms).
    """
    return hinge_sums(
        pred,
        mask,
        area.start,
        area.end,
        area.start_normal,
        area.end_normal,
        area.mask,
        margin=margin,
    )


class OffroadLoss(nn.Module):
    """Module form of :func:`offroad_loss`."""

    def __init__(
        self, margin: float = PAPER_MARGINS.offroad_margin, reduction: Reduction = "mean"
    ) -> None:
        super().__init__()
        check_reduction(reduction)
        self.margin = margin
        self.reduction: Reduction = reduction

    def forward(
        self, pred: Tensor, area: OrientedBoundary, *, valid: Tensor | None = None
    ) -> Tensor:
        """See :func:`offroad_loss`."""
        return offroad_loss(pred, area, self.margin, valid=valid, reduction=self.reduction)
