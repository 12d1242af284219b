"""Shared behaviour of the padded map containers (frozen dataclasses of per-scene tensors)."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Self

import torch
from torch import Tensor


class PaddedContainer:
    """Mixin for frozen dataclasses whose fields are ``(B, N, ...)`` tensors plus a ``mask``.

    Floating fields follow ``dtype`` in :meth:`to`; integer and boolean fields only move device.
    """

    mask: Tensor

    def _tensors(self) -> dict[str, Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]

    @property
    def batch_size(self) -> int:
        """Number of scenes ``B``."""
        return int(self.mask.shape[0])

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the coordinates."""
        return next(t.dtype for t in self._tensors().values() if t.is_floating_point())

    @property
    def device(self) -> torch.device:
        """Device of the tensors."""
        return self.mask.device

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Self:
        """Move to a device and/or floating dtype (masks and indices keep their dtype)."""
        return replace(  # type: ignore[type-var]
            self,
            **{
                name: t.to(device=device, dtype=dtype if t.is_floating_point() else None)
                for name, t in self._tensors().items()
            },
        )

    def __getitem__(self, index: int | slice | Tensor) -> Self:
        """Select scenes (keeps the batch dimension for ints too)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return replace(self, **{n: t[index] for n, t in self._tensors().items()})  # type: ignore[type-var]

    def _compact(self, keep: Tensor) -> Self:
        """Keep the entries where ``keep`` ``(B, N)`` holds, packed to the front."""
        counts = keep.sum(1)
        width = int(counts.max()) if keep.numel() else 0
        order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)[:, :width]

        def take(t: Tensor) -> Tensor:
            index = order.view(*order.shape, *([1] * (t.dim() - 2))).expand(-1, -1, *t.shape[2:])
            return t.gather(1, index)

        packed = {n: take(t) for n, t in self._tensors().items() if n != "mask"}
        mask = torch.arange(width, device=keep.device).unsqueeze(0) < counts.unsqueeze(1)
        return replace(self, **packed, mask=mask)  # type: ignore[type-var]
