"""The output contract shared by every trajectory model, and the model base class."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields, replace
from typing import Self

import torch
from torch import Tensor, nn

from ontrack.data.batch import AgentBatch


@dataclass(frozen=True)
class ModelOutput:
    """A multimodal prediction for the target agent of each sample, in the agent frame.

    Each mode is a sequence of bivariate Gaussians over the future positions; the mixture
    weights are ``probabilities``.

    Attributes:
        trajectories: ``(B, M, T, 2)`` mean future positions, metres, agent frame.
        scale: ``(B, M, T, 2)`` standard deviations ``(sigma_x, sigma_y)``, metres, > 0.
        correlation: ``(B, M, T)`` correlation coefficient ``rho`` in ``(-1, 1)`` (all zeros
            for models that predict axis-aligned Gaussians).
        logits: ``(B, M)`` unnormalised mode scores.
        probabilities: ``(B, M)`` mode probabilities, ``softmax(logits)``; rows sum to 1.
    """

    trajectories: Tensor
    scale: Tensor
    correlation: Tensor
    logits: Tensor
    probabilities: Tensor

    @property
    def num_modes(self) -> int:
        """Number of modes ``M``."""
        return int(self.trajectories.shape[1])

    @property
    def future_steps(self) -> int:
        """Number of future steps ``T``."""
        return int(self.trajectories.shape[2])

    def detach(self) -> Self:
        """A copy with every tensor detached from the autograd graph."""
        return replace(self, **{f.name: getattr(self, f.name).detach() for f in fields(self)})

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Self:
        """Move every tensor (floating ones also to ``dtype``)."""
        return replace(
            self,
            **{f.name: getattr(self, f.name).to(device=device, dtype=dtype) for f in fields(self)},
        )


class TrajectoryModel(nn.Module, ABC):
    """Base class of the trajectory models: an :class:`AgentBatch` in, a :class:`ModelOutput` out.

    Subclasses set :attr:`num_modes` and :attr:`future_steps` and implement :meth:`forward` and
    :meth:`loss` (the model's own training objective, before any auxiliary map losses).

    Attributes:
        num_modes: number of predicted modes ``M``.
        future_steps: number of predicted future steps ``T``.
    """

    num_modes: int
    future_steps: int

    def __init__(self, num_modes: int, future_steps: int) -> None:
        super().__init__()
        if num_modes < 1:
            raise ValueError(f"num_modes must be >= 1, got {num_modes}")
        if future_steps < 1:
            raise ValueError(f"future_steps must be >= 1, got {future_steps}")
        self.num_modes = num_modes
        self.future_steps = future_steps

    @abstractmethod
    def forward(self, batch: AgentBatch) -> ModelOutput:
        """Predict ``M`` modes of the target's future for every sample of ``batch``."""

    @abstractmethod
    def loss(self, output: ModelOutput, batch: AgentBatch) -> tuple[Tensor, dict[str, Tensor]]:
        """The model's own objective.

        Args:
            output: the prediction for ``batch``.
            batch: the batch with ``future`` ``(B, T, 2)`` and ``future_valid`` ``(B, T)``.

        Returns:
            The scalar loss and its named parts (detached scalars, for logging).
        """

    def __call__(self, batch: AgentBatch) -> ModelOutput:
        """Run :meth:`forward` (typed wrapper around :meth:`nn.Module.__call__`)."""
        output: ModelOutput = super().__call__(batch)
        return output

    def num_parameters(self, trainable_only: bool = True) -> int:
        """Number of (trainable) scalar parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    def _check_future(self, batch: AgentBatch) -> None:
        steps = int(batch.future.shape[1])
        if steps != self.future_steps:
            raise ValueError(
                f"batch.future has {steps} steps but the model predicts {self.future_steps}"
            )
