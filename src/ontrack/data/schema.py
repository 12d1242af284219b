"""The one table of per-sample fields: what an :class:`~ontrack.data.samples.AgentSample` holds.

Every consumer of the per-sample fields reads this table instead of keeping its own list: the
sample's array fields (:data:`~ontrack.data.samples.ARRAY_FIELDS`), the shard arrays of the cache
(:func:`~ontrack.data.cache.samples_to_arrays` / :func:`~ontrack.data.cache.sample_from_arrays`),
the collation into an :class:`~ontrack.data.batch.AgentBatch`
(:func:`~ontrack.data.samples.collate_samples`) and the batch's field list. The typed dataclasses
stay the contract; ``tests/data/test_schema.py`` checks that their fields, in order, and their
annotations agree with this table.

Kinds (:data:`FieldKind`):

- ``"fixed"``: an array of the same shape in every sample cut with one
  :class:`~ontrack.data.samples.SampleConfig`; stacked along a new batch axis.
- ``"ragged"``: an array whose leading axis varies between samples; the fields of one *group*
  share that length. The cache concatenates them with ``<group>_offsets``; the collation pads
  the group into one batch attribute (:data:`RAGGED_GROUPS`).
- ``"pose"``: the world pose of the agent frame, float64 in the sample, the cache and the
  batch whatever the batch's floating dtype (a shape ``()`` pose is a Python ``float`` in the
  sample).
- ``"string"``: one string per sample (a tuple of ``B`` strings in the batch).
- ``"extras"``: the JSON-able metadata dict.

Shape symbols (:data:`SHAPE_SYMBOLS`) name the :class:`~ontrack.data.samples.SampleConfig`
attribute that sets an axis; ``E`` and ``C`` are the ragged lengths (boundary edges,
centreline points). Adding a field means one row here plus the attribute (with its docstring)
on the two dataclasses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

__all__ = [
    "FIELDS",
    "RAGGED_GROUPS",
    "SHAPE_SYMBOLS",
    "FieldKind",
    "RaggedGroup",
    "SampleField",
    "array_field_names",
    "batch_field_names",
    "fields_of_kind",
    "resolve_shape",
]

FieldKind = Literal["fixed", "ragged", "pose", "string", "extras"]

#: Axis symbol -> the :class:`~ontrack.data.samples.SampleConfig` attribute that sets it.
SHAPE_SYMBOLS = {
    "N": "num_agents",
    "H": "history_steps",
    "T": "future_steps",
    "L": "max_polylines",
    "S": "polyline_points",
}


@dataclass(frozen=True)
class SampleField:
    """One per-sample field.

    Attributes:
        name: the attribute of :class:`~ontrack.data.samples.AgentSample` (and, for every kind
            but ``"ragged"``, of :class:`~ontrack.data.batch.AgentBatch`).
        shape: the per-sample shape: symbols of :data:`SHAPE_SYMBOLS`, the ragged length
            symbol (``"E"``, ``"C"``; first axis of ragged fields only) or fixed sizes;
            ``()`` for scalars, strings and extras.
        dtype: numpy dtype name (``"float32"``, ``"float64"``, ``"int64"``, ``"bool"``), or
            ``"str"`` / ``"object"`` for strings and extras.
        kind: see :data:`FieldKind`.
        group: the ragged group (:data:`RAGGED_GROUPS`) of a ``"ragged"`` field, else None.
    """

    name: str
    shape: tuple[str | int, ...]
    dtype: str
    kind: FieldKind
    group: str | None = None


#: Every per-sample field, in the attribute order of :class:`~ontrack.data.samples.AgentSample`.
FIELDS: tuple[SampleField, ...] = (
    SampleField("agent_position", ("N", "H", 2), "float32", "fixed"),
    SampleField("agent_heading", ("N", "H"), "float32", "fixed"),
    SampleField("agent_velocity", ("N", "H", 2), "float32", "fixed"),
    SampleField("agent_size", ("N", 2), "float32", "fixed"),
    SampleField("agent_type", ("N",), "int64", "fixed"),
    SampleField("agent_valid", ("N", "H"), "bool", "fixed"),
    SampleField("polyline_position", ("L", "S", 2), "float32", "fixed"),
    SampleField("polyline_direction", ("L", "S", 2), "float32", "fixed"),
    SampleField("polyline_type", ("L",), "int64", "fixed"),
    SampleField("polyline_valid", ("L", "S"), "bool", "fixed"),
    SampleField("future", ("T", 2), "float32", "fixed"),
    SampleField("future_valid", ("T",), "bool", "fixed"),
    SampleField("area_edges", ("E", 4, 2), "float32", "ragged", "area"),
    SampleField("centerline_points", ("C", 2), "float32", "ragged", "centerline"),
    SampleField("centerline_yaw", ("C",), "float32", "ragged", "centerline"),
    SampleField("centerline_polyline", ("C",), "int64", "ragged", "centerline"),
    SampleField("origin", (2,), "float64", "pose"),
    SampleField("yaw", (), "float64", "pose"),
    SampleField("scenario_id", (), "str", "string"),
    SampleField("track_id", (), "str", "string"),
    SampleField("extras", (), "object", "extras"),
)


@dataclass(frozen=True)
class RaggedGroup:
    """Ragged fields that share their leading length, and the batch attribute they become.

    Attributes:
        name: the group (the cache stores its ``<name>_offsets``).
        batch_attribute: the :class:`~ontrack.data.batch.AgentBatch` attribute (a padded,
            masked container) built from the group's fields.
        fields: the group's field names, in table order.
    """

    name: str
    batch_attribute: str
    fields: tuple[str, ...]


_BATCH_ATTRIBUTE = {"area": "area", "centerline": "centerlines"}

#: Ragged group name -> its :class:`RaggedGroup`, in table order.
RAGGED_GROUPS: dict[str, RaggedGroup] = {
    g: RaggedGroup(g, _BATCH_ATTRIBUTE[g], tuple(f.name for f in FIELDS if f.group == g))
    for g in dict.fromkeys(f.group for f in FIELDS if f.group is not None)
}


def fields_of_kind(*kinds: FieldKind) -> tuple[SampleField, ...]:
    """The fields of the given kinds, in table order."""
    return tuple(f for f in FIELDS if f.kind in kinds)


def array_field_names() -> tuple[str, ...]:
    """Names of the fields that are numpy arrays in a sample (a shape-``()`` pose is a float)."""
    return tuple(f.name for f in fields_of_kind("fixed", "ragged", "pose") if f.shape)


def batch_field_names() -> tuple[str, ...]:
    """The attributes of :class:`~ontrack.data.batch.AgentBatch`, in order.

    Each field but the ragged ones is its own attribute; a ragged group is one attribute at
    the place of its first field.
    """
    names: list[str] = []
    for f in FIELDS:
        name = RAGGED_GROUPS[f.group].batch_attribute if f.group is not None else f.name
        if name not in names:
            names.append(name)
    return tuple(names)


class _HasShapeSettings(Protocol):
    @property
    def num_agents(self) -> int: ...
    @property
    def history_steps(self) -> int: ...
    @property
    def future_steps(self) -> int: ...
    @property
    def max_polylines(self) -> int: ...
    @property
    def polyline_points(self) -> int: ...


def resolve_shape(
    field: SampleField, config: _HasShapeSettings, ragged_length: int = 0
) -> tuple[int, ...]:
    """The concrete per-sample shape of ``field`` under ``config``.

    Args:
        field: the field.
        config: a :class:`~ontrack.data.samples.SampleConfig` (any object with the
            :data:`SHAPE_SYMBOLS` attributes).
        ragged_length: the value of a ragged length symbol (``E``, ``C``).

    Raises:
        ValueError: for a symbol that is neither in :data:`SHAPE_SYMBOLS` nor the leading
            axis of a ragged field.
    """
    out: list[int] = []
    for axis, s in enumerate(field.shape):
        if isinstance(s, int):
            out.append(s)
        elif s in SHAPE_SYMBOLS:
            out.append(int(getattr(config, SHAPE_SYMBOLS[s])))
        elif field.kind == "ragged" and axis == 0:
            out.append(ragged_length)
        else:
            raise ValueError(f"field {field.name}: unknown shape symbol {s!r}")
    return tuple(out)
