"""Which implementation runs a geometry operation: the one backend choice of the library.

Every public operation of :mod:`ontrack.geometry` (the nearest-element search, the signed
distance, the offroad hinge sums, the direction costs and sums) takes a ``backend`` and asks
:func:`resolve_backend` what it means for its tensors:

- ``"numba"``: compiled CPU kernels (:mod:`ontrack.geometry._numba_kernels`), the default for
  CPU tensors;
- ``"triton"``: tiled GPU kernels (:mod:`ontrack.geometry._triton_kernels`), the default for
  CUDA tensors when Triton is installed (``pip install "ontrack[gpu]"``); CPU tensors run them in
  Triton's interpreter with ``TRITON_INTERPRET=1``;
- ``"torch"``: tensor operations on any device (:mod:`ontrack.geometry.culled_search`), the
  default elsewhere and the only backend for a custom cost.

The environment variable ``ONTRACK_SEARCH_BACKEND`` (``torch``, ``numba`` or ``triton``)
overrides ``"auto"``.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Literal

import torch

from ontrack.geometry._numba_kernels import workspace_bytes as numba_workspace_bytes

__all__ = [
    "Backend",
    "ResolvedBackend",
    "numba_workspace_bytes",
    "resolve_backend",
    "triton_installed",
    "triton_interpreted",
]

#: Implementation of a geometry operation.
Backend = Literal["auto", "numba", "torch", "triton"]
#: A backend that :func:`resolve_backend` can choose.
ResolvedBackend = Literal["numba", "torch", "triton"]


def triton_installed() -> bool:
    """Whether the optional ``triton`` package (``ontrack[gpu]``) can be imported."""
    return importlib.util.find_spec("triton") is not None


def triton_interpreted() -> bool:
    """Whether Triton kernels run in its CPU interpreter (``TRITON_INTERPRET=1``)."""
    return os.environ.get("TRITON_INTERPRET", "") not in ("", "0")


def resolve_backend(
    backend: str, device: torch.device, *, custom_cost: bool = False
) -> ResolvedBackend:
    """The backend that ``backend`` means for tensors on ``device`` (module docstring).

    ``"auto"`` takes ``"numba"`` for CPU tensors without a custom cost, ``"triton"`` for CUDA
    tensors without a custom cost when Triton is installed, and ``"torch"`` otherwise;
    ``ONTRACK_SEARCH_BACKEND`` overrides it.

    Raises:
        ValueError: for an unknown name, ``"numba"`` off the CPU, ``"triton"`` without Triton
            or on a device it cannot run on, or either of them with a custom cost.
    """
    requested = os.environ.get("ONTRACK_SEARCH_BACKEND", "") if backend == "auto" else backend
    if requested not in ("", "auto", "torch", "numba", "triton"):
        raise ValueError(
            f"backend: expected 'auto', 'torch', 'numba' or 'triton', got {requested!r}"
        )
    if requested == "numba":
        if device.type != "cpu" or custom_cost:
            raise ValueError("backend 'numba' needs CPU tensors and a built-in cost model")
        return "numba"
    if requested == "triton":
        if custom_cost:
            raise ValueError("backend 'triton' needs a built-in cost model")
        if not triton_installed():
            raise ValueError("backend 'triton' needs Triton: pip install \"ontrack[gpu]\"")
        if device.type != "cuda" and not (device.type == "cpu" and triton_interpreted()):
            raise ValueError(
                f"backend 'triton' needs CUDA tensors (got {device.type}), or CPU tensors with "
                "TRITON_INTERPRET=1 (Triton's interpreter)"
            )
        return "triton"
    if requested == "torch" or custom_cost:
        return "torch"
    if device.type == "cpu":
        return "numba"
    if device.type == "cuda" and triton_installed():
        return "triton"
    return "torch"
