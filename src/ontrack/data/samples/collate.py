"""Collation of samples into an :class:`~ontrack.data.batch.AgentBatch`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from ontrack.data import schema
from ontrack.data.batch import AgentBatch
from ontrack.data.samples.sample import AgentSample
from ontrack.data.scene import BoolArray, MapKind
from ontrack.maps.boundary import DrivableArea, OrientedBoundary, RoadEdges
from ontrack.maps.centerlines import Centerlines


def _boundary_class(samples: Sequence[AgentSample]) -> type[OrientedBoundary]:
    """The container class of a batch's map boundary (see :func:`collate_samples`)."""
    default = MapKind.DRIVABLE_AREA
    kinds = {str(s.extras.get("map_kind", default)) for s in samples} - {MapKind.NONE}
    if kinds == {MapKind.ROAD_EDGES}:
        return RoadEdges
    if kinds <= {MapKind.DRIVABLE_AREA}:
        return DrivableArea
    return OrientedBoundary


def collate_samples(
    samples: Sequence[AgentSample],
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    map_dtype: torch.dtype | None = None,
) -> AgentBatch:
    """Stack samples into an :class:`AgentBatch`.

    Fixed-size fields are stacked; map boundaries are padded by
    :meth:`~ontrack.maps.boundary.OrientedBoundary.from_edge_arrays` (which keeps every edge
    and pseudo-normal exactly, the open ends of road edges included) and centrelines to the
    largest point count, with masks. The boundary's class follows the samples'
    ``extras["map_kind"]``: :class:`DrivableArea` when every sample has a drivable area,
    :class:`RoadEdges` when every sample has road edges, their base
    :class:`OrientedBoundary` for a mix (samples without the key count as drivable areas).
    ``origin`` and ``yaw`` are float64 whatever ``dtype`` is, so that predictions map back to
    city coordinates exactly (see :func:`~ontrack.geometry.frames.to_world`).

    Args:
        samples: at least one sample, all cut with the same
            :class:`~ontrack.data.samples.SampleConfig` shapes.
        dtype: floating dtype of the tensors.
        device: device of the tensors.
        map_dtype: floating dtype of the map containers (``area``, ``centerlines``) when it
            differs from ``dtype``: e.g. float32 model inputs with float64 maps for scoring,
            cast once from the samples' own arrays (``dtype`` when None).

    Raises:
        ValueError: for an empty list or samples whose fixed-size fields disagree in shape
            (naming the field and sample index).
    """
    if not samples:
        raise ValueError("samples: expected at least one sample")

    def stack(name: str) -> Tensor:
        arrays = [getattr(s, name) for s in samples]
        for b, a in enumerate(arrays):
            if a.shape != arrays[0].shape:
                raise ValueError(
                    f"samples[{b}].{name}: shape {a.shape} differs from samples[0]'s "
                    f"{arrays[0].shape} (were they cut with different SampleConfigs?)"
                )
        t = torch.as_tensor(np.stack(arrays), device=device)
        return t.to(dtype) if t.is_floating_point() else t

    values: dict[str, Any] = {f.name: stack(f.name) for f in schema.fields_of_kind("fixed")}
    for group in schema.RAGGED_GROUPS.values():
        values[group.batch_attribute] = _RAGGED_COLLATORS[group.name](
            samples, map_dtype or dtype, device
        )
    for f in schema.fields_of_kind("pose"):
        pose = np.stack([np.asarray(getattr(s, f.name), dtype=np.float64) for s in samples])
        values[f.name] = torch.as_tensor(pose, dtype=torch.float64, device=device)
    for f in schema.fields_of_kind("string"):
        values[f.name] = tuple(str(getattr(s, f.name)) for s in samples)
    for f in schema.fields_of_kind("extras"):
        values[f.name] = tuple(dict(getattr(s, f.name)) for s in samples)
    return AgentBatch(**values)


def _collate_area(
    samples: Sequence[AgentSample], dtype: torch.dtype, device: torch.device | str | None
) -> OrientedBoundary:
    return _boundary_class(samples).from_edge_arrays(
        [s.area_edges for s in samples], dtype=dtype, device=device
    )


def _pad_group(
    samples: Sequence[AgentSample], group: schema.RaggedGroup
) -> tuple[dict[str, NDArray[Any]], BoolArray]:
    """The group's fields zero-padded to the batch's largest length, and the mask.

    Returns:
        ``(padded, mask)``: field name -> ``(B, W, ...)`` array (floating fields float64) and
        the ``(B, W)`` bool mask of real entries, ``W`` the largest length in the batch.
    """
    lengths = [len(getattr(s, group.fields[0])) for s in samples]
    width = max(lengths)
    mask = np.arange(width)[None, :] < np.asarray(lengths)[:, None]
    padded: dict[str, NDArray[Any]] = {}
    for f in schema.FIELDS:
        if f.group != group.name:
            continue
        rest = np.shape(getattr(samples[0], f.name))[1:]
        # floating fields pad in float64, which keeps whatever precision the samples carry;
        # the cast to the batch's dtype happens once, on the tensor
        kind = np.dtype(f.dtype)
        out = np.zeros((len(samples), width, *rest), np.float64 if kind.kind == "f" else kind)
        for i, s in enumerate(samples):
            out[i, : lengths[i]] = getattr(s, f.name)
        padded[f.name] = out
    return padded, mask


def _collate_centerlines(
    samples: Sequence[AgentSample], dtype: torch.dtype, device: torch.device | str | None
) -> Centerlines:
    padded, mask = _pad_group(samples, schema.RAGGED_GROUPS["centerline"])
    return Centerlines(
        points=torch.as_tensor(padded["centerline_points"], dtype=dtype, device=device),
        yaw=torch.as_tensor(padded["centerline_yaw"], dtype=dtype, device=device),
        polyline=torch.as_tensor(padded["centerline_polyline"], device=device),
        mask=torch.as_tensor(mask, device=device),
    )


#: Ragged group -> the function that pads it into its :class:`AgentBatch` attribute.
_RAGGED_COLLATORS = {"area": _collate_area, "centerline": _collate_centerlines}
