"""The lateral warps of the Scene Attack (Bahari et al., CVPR 2022) and their exact derivatives.

Every warp acts in the **agent frame** (origin at the target's current position, +x along its
heading) and moves points sideways only::

    warp(x, y)   = (x, y + f(x))        unwarp(x, y) = (x, y - f(x))

with ``f = 0`` for ``x < border`` (5 m by default) and, writing ``u = x - border`` (the x
coordinate, not an arc length) and ``P`` the power in metres:

- ``"smooth_turn"``: ``g(u) = P u^3 / 3000`` for ``0 <= u < 10``, then continued linearly with
  the slope it reached, ``g(u) = P u / 10 - 2 P / 3`` for ``u >= 10``. Value and slope are
  continuous at ``u = 10`` (``P / 3`` and ``P / 10``); the second derivative jumps from
  ``P / 50`` to 0.
- ``"double_turn"``: ``g(u) - g(u - 10)``, an S-shaped lane shift of exactly ``P`` metres for
  ``u >= 20`` (``x >= 25`` m by default).
- ``"ripple_road"``: ``P (1 - cos(2 pi u / 60))``, peaking at ``2 P`` for ``u = 30``.

The map ``(x, y) -> (x, y + f(x))`` has Jacobian ``[[1, 0], [f'(x), 1]]`` (determinant 1): it is
a bijection that keeps orientation (the road stays on the left of oriented edges) and area.
Tangent vectors map as ``(dx, dy) -> (dx, dy + f' dx)`` and normals as
``(nx, ny) -> (nx - f' ny, ny)`` (the inverse transpose).

The first and second derivatives are exact closed forms on every piece (the linear continuation
included: the smooth turn's slope for ``u >= 10`` is ``P / 10``). Where a derivative jumps (the
second derivative at ``u = 0`` and at the joins) the value on the right is returned. The points
where ``x`` is below the border are returned bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum
from typing import Any, NamedTuple, TypeVar, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from ontrack.formats.evaluation.files import AttackProtocol, variant_label

__all__ = [
    "BORDER",
    "KINDS",
    "POWERS",
    "S_ATTACK_POWERS",
    "S_ATTACK_VARIANTS",
    "TABLE_II_VARIANTS",
    "AttackKind",
    "AttackProtocol",
    "AttackVariant",
    "lateral_offset",
    "min_turn_radius",
    "nonlinear_interval",
    "parse_variants",
    "protocol_powers",
    "speed_limit",
    "unwarp_points",
    "warp_directions",
    "warp_points",
]


class AttackKind(StrEnum):
    """The three attack types, in the order of the paper's Table II (files keep the values)."""

    SMOOTH_TURN = "smooth_turn"
    DOUBLE_TURN = "double_turn"
    RIPPLE_ROAD = "ripple_road"


#: The attack types' names, in the order of the paper's Table II.
KINDS: tuple[str, ...] = tuple(AttackKind)
#: Powers (metres) of the paper's Table II, one deterministic variant per (type, power).
POWERS = (-3.0, -2.0, -1.0, 1.0, 2.0, 3.0)
#: Powers (metres) of the original Scene Attack benchmark: -9..9 except 0.
S_ATTACK_POWERS = tuple(float(p) for p in range(-9, 10) if p != 0)
#: Default border: the warp leaves ``x < BORDER`` metres untouched.
BORDER = 5.0

#: Length (m) of the smooth turn's cubic part; the double turn's two turns are this far apart.
_TURN_LENGTH = 10.0
#: Wavelength (m) of the ripple road.
_RIPPLE_LENGTH = 60.0
#: Friction coefficient and gravity of the feasibility limit ``v <= sqrt(mu g R)``.
FRICTION = 0.7
GRAVITY = 9.8
#: Length (m) past the border over which the smallest turn radius is taken (x in [5, 65] m).
CURVATURE_WINDOW = 60.0

_A = TypeVar("_A", Tensor, NDArray[np.floating[Any]])


class AttackVariant(NamedTuple):
    """One attacked scene variant: a warp type from :data:`KINDS` and a power in metres."""

    kind: AttackKind | str
    power: float

    def __str__(self) -> str:
        return variant_label(self.kind, self.power)


#: The 18 variants of the paper's Table II, type-major: every type with every power.
TABLE_II_VARIANTS: tuple[AttackVariant, ...] = tuple(
    AttackVariant(kind, power) for kind in AttackKind for power in POWERS
)


#: The 54 variants of the original benchmark (:attr:`AttackProtocol.S_ATTACK`), type-major.
S_ATTACK_VARIANTS: tuple[AttackVariant, ...] = tuple(
    AttackVariant(kind, power) for kind in AttackKind for power in S_ATTACK_POWERS
)


def protocol_powers(protocol: AttackProtocol | str) -> tuple[float, ...]:
    """The powers a protocol attacks with (what ``all`` and a bare kind mean).

    :data:`S_ATTACK_POWERS` for ``s-attack``, else :data:`POWERS` (the paper's Table II).

    Raises:
        ValueError: for an unknown protocol, listing the known ones.
    """
    try:
        how = AttackProtocol(protocol)
    except ValueError:
        names = ", ".join(p.value for p in AttackProtocol)
        raise ValueError(f"protocol: expected one of {names}, got {protocol!r}") from None
    return S_ATTACK_POWERS if how is AttackProtocol.S_ATTACK else POWERS


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {kind!r}")


def _check_scalar(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def parse_variants(
    spec: str | Sequence[str] | None, protocol: AttackProtocol | str = AttackProtocol.FAITHFUL
) -> tuple[AttackVariant, ...]:
    """Parse a variant list as given on a command line.

    Args:
        spec: ``"all"`` (every kind with every power of the protocol: the 18
            :data:`TABLE_II_VARIANTS`, or the 54 :data:`S_ATTACK_VARIANTS` for ``s-attack``),
            or comma-separated items, each ``KIND:POWER`` (``"smooth_turn:2,ripple_road:-1"``,
            any finite power in metres) or a bare ``KIND`` (that type with every power of the
            protocol, :func:`protocol_powers`); a list of such strings is joined. ``None``,
            ``""`` and ``"none"`` give no variant.
        protocol: the :class:`AttackProtocol` whose powers ``all`` and a bare ``KIND`` mean.

    Returns:
        The variants in the order given, duplicates removed.

    Raises:
        ValueError: naming the item that is not ``all``, a known kind or ``KIND:POWER``, or
            an unknown protocol.
    """
    powers = protocol_powers(protocol)
    if spec is None:
        return ()
    text = spec if isinstance(spec, str) else ",".join(spec)
    out: list[AttackVariant] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item or item.lower() == "none":
            continue
        if item.lower() == "all":
            out.extend(AttackVariant(k, p) for k in AttackKind for p in powers)
            continue
        kind, sep, power_text = item.partition(":")
        kind = kind.strip()
        if kind not in KINDS:
            raise ValueError(
                f"attack variant {item!r}: expected 'all', a kind ({', '.join(KINDS)}) or "
                "KIND:POWER such as smooth_turn:2"
            )
        kind = AttackKind(kind)
        if not sep:
            out.extend(AttackVariant(kind, p) for p in powers)
            continue
        try:
            power = float(power_text)
        except ValueError:
            power = math.nan
        if not math.isfinite(power):
            raise ValueError(
                f"attack variant {item!r}: expected a finite power in metres after the colon, "
                f"got {power_text!r}"
            )
        out.append(AttackVariant(kind, power))
    return tuple(dict.fromkeys(out))


def nonlinear_interval(kind: str, border: float = BORDER) -> tuple[float, float]:
    """The x interval ``(lo, hi)`` on which the warp bends straight lines (``f'' != 0``).

    Outside it the warp is affine (the identity below ``border``, a shear plus shift on the
    smooth turn's linear part, a pure shift past the double turn), so a straight edge stays
    exactly straight there and needs no densification.
    """
    _check_kind(kind)
    if kind == "smooth_turn":
        return border, border + _TURN_LENGTH
    if kind == "double_turn":
        return border, border + 2 * _TURN_LENGTH
    return border, math.inf


def _backend(x: Any) -> Any:
    return torch if isinstance(x, Tensor) else np


def _smooth_turn(u: _A, power: float, derivative: int) -> _A:
    """``g`` (or its derivative) of the smooth turn at ``u = x - border``; 0 for ``u < 0``."""
    xp = _backend(u)
    zero = xp.zeros_like(u)
    cubic_part = u < _TURN_LENGTH
    if derivative == 0:
        cubic = power * u**3 / 3000.0
        linear = power * u / _TURN_LENGTH - 2.0 * power / 3.0
    elif derivative == 1:
        cubic = power * u**2 / 1000.0
        linear = zero + power / _TURN_LENGTH
    else:
        cubic = power * u / 500.0
        linear = zero
    return cast(_A, xp.where(u < 0, zero, xp.where(cubic_part, cubic, linear)))


def _offset(u: _A, kind: str, power: float, derivative: int) -> _A:
    xp = _backend(u)
    if kind == "smooth_turn":
        return _smooth_turn(u, power, derivative)
    if kind == "double_turn":
        first = _smooth_turn(u, power, derivative)
        second = _smooth_turn(u - _TURN_LENGTH, power, derivative)
        return first - second
    k = 2.0 * math.pi / _RIPPLE_LENGTH
    if derivative == 0:
        value = power * (1.0 - xp.cos(k * u))
    elif derivative == 1:
        value = power * k * xp.sin(k * u)
    else:
        value = power * k * k * xp.cos(k * u)
    return cast(_A, xp.where(u < 0, xp.zeros_like(u), value))


def lateral_offset(
    x: _A, kind: str, power: float, border: float = BORDER, *, derivative: int = 0
) -> _A:
    """The lateral offset ``f(x)`` of a warp, or its exact first or second derivative.

    Args:
        x: agent-frame x coordinates (metres), a floating tensor or numpy array of any shape.
        kind: one of :data:`KINDS`.
        power: ``P`` in metres (signed: positive bends towards +y, the agent's left).
        border: ``f = 0`` for ``x < border``.
        derivative: 0 for ``f`` (metres), 1 for ``df/dx`` (dimensionless), 2 for ``d2f/dx2``
            (1/m); at a jump of the second derivative the value on the right is returned.

    Returns:
        Same type, shape and dtype as ``x``.

    Raises:
        ValueError: for an unknown kind, a non-finite power or border, or a derivative other
            than 0, 1, 2.
    """
    _check_kind(kind)
    power = _check_scalar("power", power)
    border = _check_scalar("border", border)
    if derivative not in (0, 1, 2):
        raise ValueError(f"derivative: expected 0, 1 or 2, got {derivative!r}")
    if not isinstance(x, Tensor | np.ndarray):
        raise ValueError(f"x: expected a tensor or numpy array, got {type(x).__name__}")
    return _offset(x - border, kind, power, derivative)


def _check_points(points: Any, name: str = "points") -> None:
    if not isinstance(points, Tensor | np.ndarray):
        raise ValueError(f"{name}: expected a tensor or numpy array, got {type(points).__name__}")
    if points.ndim < 1 or points.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), got {tuple(points.shape)}")
    if not (
        points.dtype.is_floating_point
        if isinstance(points, Tensor)
        else np.issubdtype(points.dtype, np.floating)
    ):
        raise ValueError(f"{name}: expected a floating dtype, got {points.dtype}")


def _shift(points: _A, kind: str, power: float, border: float, sign: float) -> _A:
    _check_points(points)
    xp = _backend(points)
    x, y = points[..., 0], points[..., 1]
    f = lateral_offset(x, kind, power, border)
    # where() keeps the y of points below the border bit for bit (y + 0.0 would turn -0.0 into 0.0)
    moved = xp.where(x < border, y, y + f if sign > 0 else y - f)
    return cast(_A, xp.stack([x, moved], -1))


def warp_points(points: _A, kind: str, power: float, border: float = BORDER) -> _A:
    """Move agent-frame points ``(..., 2)`` to the attacked scene: ``y -> y + f(x)``.

    Args:
        points: floating tensor or numpy array ``(..., 2)``, metres (agent frame).
        kind: one of :data:`KINDS`.
        power: ``P`` in metres.
        border: points with ``x < border`` are returned unchanged, bit for bit.

    Returns:
        A new array of the same type, shape and dtype (differentiable for tensors).
    """
    return _shift(points, kind, power, border, 1.0)


def unwarp_points(points: _A, kind: str, power: float, border: float = BORDER) -> _A:
    """The exact inverse of :func:`warp_points`: ``y -> y - f(x)`` (``x`` is never changed)."""
    return _shift(points, kind, power, border, -1.0)


def warp_directions(points: _A, vectors: _A, kind: str, power: float, border: float = BORDER) -> _A:
    """Push tangent vectors at ``points`` through the warp: ``(dx, dy) -> (dx, dy + f'(x) dx)``.

    This is the exact derivative of the warped path: a velocity ``v`` at ``p`` becomes the
    velocity of ``warp(p(t))``; a unit heading vector becomes the (unnormalised) heading of the
    warped curve. Vectors at points with ``x < border`` are returned bit for bit.

    Args:
        points: ``(..., 2)`` agent-frame positions where the vectors sit.
        vectors: ``(..., 2)`` vectors, same shape.
        kind: one of :data:`KINDS`.
        power: ``P`` in metres.
        border: the warp's border.
    """
    _check_points(points)
    _check_points(vectors, "vectors")
    if tuple(points.shape) != tuple(vectors.shape):
        raise ValueError(
            f"vectors: expected the shape of points {tuple(points.shape)}, "
            f"got {tuple(vectors.shape)}"
        )
    xp = _backend(points)
    x = points[..., 0]
    slope = lateral_offset(x, kind, power, border, derivative=1)
    dx, dy = vectors[..., 0], vectors[..., 1]
    return cast(_A, xp.stack([dx, xp.where(x < border, dy, dy + slope * dx)], -1))


def min_turn_radius(kind: str, power: float, border: float = BORDER) -> float:
    """Smallest radius of curvature (m) of the warped path ``y = f(x)`` over the window.

    The curvature of the graph is ``|f''| / (1 + f'^2)^(3/2)``; its maximum over
    ``x in [border, border + 60]`` m (``[5, 65]`` by default) is taken on a 1 mm grid plus the
    joins, with the exact derivatives. ``inf`` for a power of 0.
    """
    _check_kind(kind)
    power = _check_scalar("power", power)
    if power == 0:
        return math.inf
    x = np.concatenate(
        [
            np.linspace(border, border + CURVATURE_WINDOW, 60001),
            border + np.array([_TURN_LENGTH, 2 * _TURN_LENGTH]) - 1e-12,
        ]
    )
    d1 = lateral_offset(x, kind, power, border, derivative=1)
    d2 = lateral_offset(x, kind, power, border, derivative=2)
    curvature = np.abs(d2) / (1.0 + d1 * d1) ** 1.5
    peak = float(curvature.max())
    return math.inf if peak == 0 else 1.0 / peak


def speed_limit(kind: str, power: float, border: float = BORDER) -> float:
    """The feasibility limit ``sqrt(mu g R_min)`` (m/s) of a variant (mu 0.7, g 9.8 m/s^2).

    ``R_min`` is :func:`min_turn_radius`; ``inf`` for a power of 0.
    """
    return math.sqrt(FRICTION * GRAVITY * min_turn_radius(kind, power, border))
