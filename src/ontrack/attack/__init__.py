"""Scene attack: the robustness benchmark of the paper's Table II (Bahari et al., CVPR 2022).

The road ahead of the target is bent by a lateral warp of the agent frame,
``(x, y) -> (x, y + f(x))`` with ``f = 0`` behind a border (5 m), and the whole sample follows:
drivable area (densified so it follows the bent road), centrelines and their yaw, map polylines
and their directions, every agent's history with consistent headings and velocities, and the
ground-truth future. A layer above :mod:`ontrack.maps` and :mod:`ontrack.data`, below evaluation.

- :mod:`ontrack.attack.warps`: :class:`AttackKind` (:data:`KINDS`), :func:`lateral_offset` and
  its exact derivatives, :func:`warp_points` / :func:`unwarp_points`, the speed limit,
  :data:`TABLE_II_VARIANTS` (and the original benchmark's :data:`S_ATTACK_VARIANTS`),
  :class:`AttackProtocol`, :func:`parse_variants`.
- :mod:`ontrack.attack.scene`: :func:`attack_sample` and the batched :func:`attack_batch`, built
  on the private ``_plans`` (what every power of a warp kind shares), ``_fields`` (one variant's
  warp of every field), ``_speed`` (the speed correction) and ``_kernels`` (the numba path).
"""

from ontrack.attack.scene import AttackedBatch, attack_batch, attack_sample
from ontrack.attack.warps import (
    BORDER,
    KINDS,
    POWERS,
    S_ATTACK_POWERS,
    S_ATTACK_VARIANTS,
    TABLE_II_VARIANTS,
    AttackKind,
    AttackProtocol,
    AttackVariant,
    lateral_offset,
    min_turn_radius,
    nonlinear_interval,
    parse_variants,
    protocol_powers,
    speed_limit,
    unwarp_points,
    warp_directions,
    warp_points,
)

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
    "AttackedBatch",
    "attack_batch",
    "attack_sample",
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
