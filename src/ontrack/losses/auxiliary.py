"""The combined objective ``w_orig L_orig + alpha (w_off L_off + w_dir L_dir - w_div L_div)``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

from torch import Tensor, nn

from ontrack._validation import check_prediction, check_same_batch, check_tensor, to_map_dtype
from ontrack.losses.config import PAPER_MARGINS, MapLossConfig
from ontrack.losses.direction import checked_direction_loss
from ontrack.losses.diversity import checked_diversity, feasibility_gate, feasible_modes
from ontrack.losses.offroad import checked_offroad_per_mode
from ontrack.losses.reduction import reduce
from ontrack.maps.boundary import OrientedBoundary
from ontrack.maps.centerlines import Centerlines

AuxKind = Literal["none", "offroad", "direction", "diversity", "all"]
DiversityGate = Literal["barrier", "indicator"]
DIVERSITY_GATES: tuple[DiversityGate, ...] = ("barrier", "indicator")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the combined objective.

    Attributes:
        original: ``w_orig``, weight of the model's own loss.
        alpha: ``alpha``, weight of the auxiliary sum.
        offroad: ``w_off``.
        direction: ``w_dir``.
        diversity: ``w_div`` (the diversity enters with a minus sign).
    """

    original: float = 1.0
    alpha: float = 1.0
    offroad: float = 0.0
    direction: float = 0.0
    diversity: float = 0.0

    def __post_init__(self) -> None:
        for name in ("original", "alpha", "offroad", "direction", "diversity"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"weights.{name}: expected a finite number >= 0, got {value!r}")


def _single(original: float, alpha: float, kind: str) -> LossWeights:
    return LossWeights(original=original, alpha=alpha, **{kind: 1.0})


#: The paper's weights (from its released configuration): ``(dataset, model, kind) -> weights``.
#: Single losses are given as (w_orig, alpha); the combination as (w_off, w_dir, w_div) with
#: w_orig = alpha = 1. Diversity and "all" are meant for fine-tuning a trained baseline.
PAPER_WEIGHTS: dict[tuple[str, str, str], LossWeights] = {
    ("nuscenes", "autobots", "offroad"): _single(0.01, 1, "offroad"),
    ("nuscenes", "autobots", "direction"): _single(0.01, 1, "direction"),
    ("nuscenes", "autobots", "diversity"): _single(1, 10, "diversity"),
    ("av2", "autobots", "offroad"): _single(0.003, 1, "offroad"),
    ("av2", "autobots", "direction"): _single(0.003, 1, "direction"),
    ("av2", "autobots", "diversity"): _single(1, 3, "diversity"),
    ("nuscenes", "wayformer", "offroad"): _single(0.03, 1, "offroad"),
    ("nuscenes", "wayformer", "direction"): _single(0.3, 1, "direction"),
    ("nuscenes", "wayformer", "diversity"): _single(1, 0.5, "diversity"),
    ("av2", "wayformer", "offroad"): _single(1, 1, "offroad"),
    ("av2", "wayformer", "direction"): _single(1, 1, "direction"),
    ("av2", "wayformer", "diversity"): _single(1, 1, "diversity"),
    ("nuscenes", "autobots", "all"): LossWeights(1, 1, 333, 100, 6),
    ("av2", "autobots", "all"): LossWeights(1, 1, 3333, 333, 3),
    ("nuscenes", "wayformer", "all"): LossWeights(1, 1, 33, 33, 1.5),
    ("av2", "wayformer", "all"): LossWeights(1, 1, 333, 33, 1),
}


def paper_weights(dataset: str, model: str, kind: AuxKind) -> LossWeights:
    """Weights the paper used for ``kind`` on ``dataset`` (nuscenes, av2) with ``model``.

    Raises:
        ValueError: listing the known combinations.
    """
    if kind == "none":
        return LossWeights()
    key = (dataset.lower(), model.lower(), kind)
    if key not in PAPER_WEIGHTS:
        known = ", ".join("/".join(k) for k in sorted(PAPER_WEIGHTS))
        raise ValueError(f"no paper weights for {'/'.join(key)}; known: {known}")
    return PAPER_WEIGHTS[key]


class AuxiliaryLossOutput(NamedTuple):
    """Scalars of one evaluation of :class:`AuxiliaryLoss` (means over the batch).

    Attributes:
        total: ``w_orig * original + alpha * (w_off off + w_dir dir - w_div div)``.
        offroad: mean offroad loss per mode (0 when not computed).
        direction: mean direction-consistency loss per mode (0 when not computed).
        diversity: mean diversity per scene (0 when not computed).
    """

    total: Tensor
    offroad: Tensor
    direction: Tensor
    diversity: Tensor


class AuxiliaryLoss(nn.Module):
    """The paper's auxiliary objective, applied to all modes, for any model.

    Terms whose weight is 0 are not computed, except the offroad score when diversity needs it
    to decide which modes are feasible. The offroad term is :func:`offroad_loss`'s own path
    (the fused kernel on CPU), so the trained number is the reported one.

    Args:
        weights: the weights (default: the model's loss only).
        margins: margins and thresholds of the three terms (default: the paper's).
        max_diversity_distance: optional clamp of each pair's time-averaged distance.
        diversity_gate: how the feasibility gate enters the gradient. ``"barrier"`` (default):
            :func:`~ontrack.losses.feasibility_gate`, the paper's indicator as value with a
            gradient that pulls a mode near the threshold back toward the road; ``"indicator"``:
            the detached indicator (:func:`~ontrack.losses.feasible_modes`) alone, which lets the
            diversity push a mode across the threshold unopposed. The loss value is the same.

    Raises:
        ValueError: for an unknown ``diversity_gate``.
    """

    def __init__(
        self,
        weights: LossWeights | None = None,
        *,
        margins: MapLossConfig = PAPER_MARGINS,
        max_diversity_distance: float | None = None,
        diversity_gate: DiversityGate = "barrier",
    ) -> None:
        super().__init__()
        if diversity_gate not in DIVERSITY_GATES:
            raise ValueError(
                f"diversity_gate: expected one of {DIVERSITY_GATES}, got {diversity_gate!r}"
            )
        self.diversity_gate: DiversityGate = diversity_gate
        self.weights = weights if weights is not None else LossWeights()
        self.margins = margins
        self.max_diversity_distance = max_diversity_distance

    @classmethod
    def from_paper(cls, dataset: str, model: str, kind: AuxKind) -> AuxiliaryLoss:
        """The configuration of :func:`paper_weights` with the paper's margins."""
        return cls(paper_weights(dataset, model, kind))

    def forward(
        self,
        pred: Tensor,
        *,
        area: OrientedBoundary | None = None,
        centerlines: Centerlines | None = None,
        start: Tensor | None = None,
        valid: Tensor | None = None,
        original_loss: Tensor | None = None,
    ) -> AuxiliaryLossOutput:
        """Evaluate the objective.

        Args:
            pred: ``(B, M, T, 2)`` predictions in the maps' frame.
            area: drivable area (needed for the offroad term and the diversity gate).
            centerlines: centrelines (needed for the direction term).
            start: ``(B, 2)`` current agent positions (heading of the first step).
            valid: optional mask broadcastable to ``(B, M, T)``.
            original_loss: the model's own scalar loss, weighted by ``w_orig`` into ``total``.

        Raises:
            ValueError: if a weighted term lacks the map it needs.
        """
        w = self.weights
        m = self.margins
        # The predictions are checked (shape, finite values, mask) once for all terms.
        checked, mask = check_prediction(pred, valid)
        zero = pred.new_zeros(())
        offroad = direction = diversity = zero
        feasible: Tensor | None = None
        if w.offroad > 0 or (w.diversity > 0 and area is not None):
            if area is None:
                raise ValueError("area: the offroad term has a weight but no drivable area")
            check_same_batch("pred", pred, area.batch_size, "the drivable area")
            per_mode, mode_valid = checked_offroad_per_mode(
                to_map_dtype("pred", checked, area.dtype, "the map"), mask, area, m.offroad_margin
            )
            offroad = reduce(per_mode, mode_valid, "mean")
            if self.diversity_gate == "barrier":
                feasible = feasibility_gate(per_mode, m.feasibility_threshold)
            else:
                feasible = feasible_modes(per_mode, m.feasibility_threshold)
        if w.direction > 0:
            if centerlines is None:
                raise ValueError("centerlines: the direction term has a weight but no centrelines")
            check_same_batch("pred", pred, centerlines.batch_size, "the centrelines")
            if start is not None:
                check_tensor("start", start, ndim=2, last_dim=2)
                check_same_batch("start", start, pred.shape[0], "pred")
            lanes_pred = to_map_dtype("pred", checked, centerlines.dtype, "the centrelines")
            direction = checked_direction_loss(lanes_pred, mask, centerlines, start, m, "mean")
        if w.diversity > 0:
            diversity = checked_diversity(
                checked, mask, feasible, self.max_diversity_distance, "mean"
            )
        auxiliary = w.offroad * offroad + w.direction * direction - w.diversity * diversity
        total = w.alpha * auxiliary
        if original_loss is not None:
            total = total + w.original * original_loss
        return AuxiliaryLossOutput(total, offroad, direction, diversity)
