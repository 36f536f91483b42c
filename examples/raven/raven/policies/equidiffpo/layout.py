r"""How EquiDiffPo's inputs and outputs transform under C_N, the rotations about the world vertical axis.

A rotation ``g`` by ``θ`` about the world z axis acts on

- an end-effector position (relative to the rotation centre) ``p``: ``(p_x, p_y)`` rotates (the irrep
  :math:`\rho_1`), ``p_z`` is invariant;
- a rotation matrix ``R`` of a pose (``R -> g R``): every column rotates like a vector, so each column's
  ``(x, y)`` is a :math:`\rho_1` and its ``z`` is invariant;
- a world-frame rotation offset ``ΔR = R_target R_t^T`` (``ΔR -> g ΔR g^T``): with ``ΔR = [[A, b], [c^T, d]]``
  (``A`` 2x2), ``b`` and ``c`` are :math:`\rho_1`, ``d``, ``(A_00 + A_11) / 2`` and ``(A_10 - A_01) / 2``
  are invariant and ``((A_00 - A_11) / 2, (A_01 + A_10) / 2)`` rotates by ``2θ`` (:math:`\rho_2`);
- gripper commands and states: invariant.

:class:`ActionLayout` is the fixed, invertible change of basis from an action step in its natural layout
(position or offset, rotation, gripper) to escnn's field layout (the :math:`\rho_1` and :math:`\rho_2`
pairs first, then the invariants), so a :class:`escnn.nn.GeometricTensor` of the action transforms right.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from escnn import gspaces
from escnn import nn as enn
from escnn.group import cyclic_group
from torch import Tensor

__all__ = ["ActionLayout", "absolute_layout", "relative_layout", "proprio_field_type", "proprio_features", "cyclic_gspace"]


@dataclass(frozen=True)
class ActionLayout:
    """One arm's action step: ``natural_dim`` numbers, ``basis @ natural`` in the field layout of ``irreps``.

    Attributes:
        name: ``"absolute"`` or ``"relative"``.
        natural_dim: size of the natural layout.
        basis: ``(natural_dim, natural_dim)`` change of basis, natural -> fields (orthogonal).
        irreps: per field, the irrep frequency (0 = invariant, 1 = ``θ``, 2 = ``2θ``), in field order.
    """

    name: str
    natural_dim: int
    basis: tuple[tuple[float, ...], ...]
    irreps: tuple[int, ...]

    def field_type(self, gspace: gspaces.GSpace, arms: int) -> enn.FieldType:
        """The escnn field type of ``arms`` action steps side by side."""
        reps = []
        for _ in range(arms):
            reps += [gspace.fibergroup.irrep(k) if k else gspace.trivial_repr for k in self.irreps]
        return enn.FieldType(gspace, reps)

    def to_fields(self, natural: Tensor) -> Tensor:
        """``(..., natural_dim)`` -> ``(..., natural_dim)`` in the field layout."""
        return natural @ torch.tensor(self.basis, dtype=natural.dtype, device=natural.device).T

    def from_fields(self, fields: Tensor) -> Tensor:
        """Inverse of :meth:`to_fields` (the basis is orthogonal)."""
        return fields @ torch.tensor(self.basis, dtype=fields.dtype, device=fields.device)


def _permutation(order: list[int], n: int) -> tuple[tuple[float, ...], ...]:
    rows = []
    for i in order:
        row = [0.0] * n
        row[i] = 1.0
        rows.append(tuple(row))
    return tuple(rows)


def absolute_layout() -> ActionLayout:
    """Absolute targets, natural layout ``[p (3) | R[:, 0] (3) | R[:, 1] (3) | gripper (1)]`` (6D rotation = first
    two columns): fields ``ρ1 (p_x, p_y), ρ1 (col0 xy), ρ1 (col1 xy)``, invariants ``p_z, col0_z, col1_z, gripper``."""
    return ActionLayout("absolute", 10, _permutation([0, 1, 3, 4, 6, 7, 2, 5, 8, 9], 10), (1, 1, 1, 0, 0, 0, 0))


def relative_layout() -> ActionLayout:
    """World-frame offsets, natural layout ``[Δp (3) | ΔR row-major (9) | gripper (1)]`` (13 numbers, as
    EquiDiffPo's relative variant): fields ``ρ1 (Δp_x, Δp_y), ρ1 (b), ρ1 (c), ρ2``, invariants
    ``Δp_z, d, trace part, skew part, gripper`` (see the module notes)."""
    n = 13
    h = 0.5 ** 0.5
    rows: list[list[float]] = []

    def unit(*pairs: tuple[int, float]) -> None:
        row = [0.0] * n
        for i, v in pairs:
            row[i] = v
        rows.append(row)

    # natural indices: Δp 0..2; ΔR[i, j] at 3 + 3 i + j; gripper 12
    R = lambda i, j: 3 + 3 * i + j  # noqa: E731
    unit((0, 1.0)); unit((1, 1.0))  # ρ1: Δp xy
    unit((R(0, 2), 1.0)); unit((R(1, 2), 1.0))  # ρ1: b = ΔR[0:2, 2]
    unit((R(2, 0), 1.0)); unit((R(2, 1), 1.0))  # ρ1: c = ΔR[2, 0:2]
    unit((R(0, 0), h), (R(1, 1), -h)); unit((R(0, 1), h), (R(1, 0), h))  # ρ2: symmetric traceless part of A
    unit((2, 1.0))  # Δp_z
    unit((R(2, 2), 1.0))  # d
    unit((R(0, 0), h), (R(1, 1), h))  # trace part of A
    unit((R(1, 0), h), (R(0, 1), -h))  # skew part of A
    unit((12, 1.0))  # gripper
    return ActionLayout("relative", n, tuple(tuple(r) for r in rows), (1, 1, 1, 2, 0, 0, 0, 0, 0))


def proprio_field_type(gspace: gspaces.GSpace, gripper_dims: list[int] | tuple[int, ...]) -> enn.FieldType:
    """Per arm: ``ρ1 × 3`` (position xy, rotation columns 0 and 1 xy), then ``3 + G`` invariants
    (position z, the columns' z, the gripper state)."""
    rho1, triv = gspace.fibergroup.irrep(1), gspace.trivial_repr
    reps = []
    for g in gripper_dims:
        reps += [rho1] * 3 + [triv] * (3 + int(g))
    return enn.FieldType(gspace, reps)


def proprio_features(position: Tensor, rotation: Tensor, gripper: Tensor) -> Tensor:
    """One arm's proprioception in the layout of :func:`proprio_field_type`.

    Args:
        position: ``(..., 3)`` end-effector position relative to the rotation centre (normalized).
        rotation: ``(..., 3, 3)`` end-effector rotation (end-effector-to-world).
        gripper: ``(..., G)`` normalized gripper state.
    """
    c0, c1 = rotation[..., :, 0], rotation[..., :, 1]
    return torch.cat([position[..., :2], c0[..., :2], c1[..., :2], position[..., 2:], c0[..., 2:], c1[..., 2:], gripper], -1)


def cyclic_gspace(order: int) -> gspaces.GSpace:
    """The group C_N acting on no base space (the fibres of the non-image features)."""
    return gspaces.no_base_space(cyclic_group(order))
