"""End-effector-relative actions.

RAVEN predicts each arm's trajectory in the frame of that arm's current end effector ``P_t``
(a pose, end-effector-to-world). For an absolute target pose ``T_target[k]`` (world frame):

    T_rel[k] = P_t^{-1} @ T_target[k]

and one action step is the 10-vector ``(translation of T_rel (3) | 6D rotation of T_rel (6) | gripper (1))``,
the 6D rotation being the first two columns of the rotation matrix (Zhou et al. 2019). Going back,
the 6D part is orthonormalised by Gram-Schmidt and ``T_target[k] = P_t @ T_rel[k]``.

Relative actions are invariant under a global ``g`` (``(g P)^{-1} (g T) = P^{-1} T``), so a network that
predicts them from canonical features stays equivariant; absolute targets move with ``g``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from geotok.groups import SE3
from geotok.groups import matrix_to_rot6d, rot6d_to_matrix
from geotok.groups.validation import check_finite, check_shape, check_tensor, check_unit_quaternion

__all__ = [
    "ACTION_DIM",
    "TRANSLATION",
    "ROTATION",
    "GRIPPER",
    "check_targets",
    "absolute_to_relative",
    "relative_to_absolute",
    "relative_to_poses",
    "absolute_to_vectors",
    "vectors_to_absolute",
]

ACTION_DIM = 10
TRANSLATION = slice(0, 3)
ROTATION = slice(3, 9)
GRIPPER = slice(9, 10)


def _check_last(x: Tensor, n: int, name: str) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim < 1 or x.shape[-1] != n:
        raise ValueError(f"{name}: expected shape (..., {n}), got {tuple(x.shape)}")


def check_targets(target_pos: Tensor, target_quat_wxyz: Tensor, name: str = "action") -> None:
    """Checks an arm's demonstrated targets where they enter: positions ``(..., 3)`` finite, quaternions
    ``(..., 4)`` of unit norm (renormalize stored ones first, :func:`raven.observation.unit_quat_wxyz`).

    Raises:
        TypeError, ValueError: naming ``{name}.target_pos`` or ``{name}.target_quat_wxyz``.
    """
    check_tensor(target_pos, f"{name}.target_pos")
    check_shape(target_pos, f"{name}.target_pos", (3,))
    check_finite(target_pos, f"{name}.target_pos")
    check_tensor(target_quat_wxyz, f"{name}.target_quat_wxyz")
    check_unit_quaternion(target_quat_wxyz, f"{name}.target_quat_wxyz")


def absolute_to_relative(
    eef_pose: SE3, target_pos: Tensor, target_quat_wxyz: Tensor, gripper: Tensor, *, validate: bool = True
) -> Tensor:
    """Absolute world-frame targets -> end-effector-relative 10-vectors.

    Args:
        eef_pose: current end-effector pose ``P_t``, batch shape ``(...)``.
        target_pos: ``(..., K, 3)`` target positions (world).
        target_quat_wxyz: ``(..., K, 4)`` target orientations (unit quaternions, w first).
        gripper: ``(..., K, 1)`` gripper commands.
        validate: check the targets' values (finite positions, unit quaternions); ``False`` for targets
            checked where they entered (no value is read back on the host then).

    Returns:
        ``(..., K, 10)``: translation (3), 6D rotation (6), gripper (1) of ``P_t^{-1} T_target[k]``.
    """
    if not isinstance(eef_pose, SE3):
        raise TypeError(f"eef_pose: expected an SE3, got {type(eef_pose).__name__}")
    _check_last(target_pos, 3, "target_pos")
    _check_last(target_quat_wxyz, 4, "target_quat_wxyz")
    _check_last(gripper, 1, "gripper")
    targets = SE3.from_pos_quat_wxyz(target_pos, target_quat_wxyz, validate=validate)
    rel = eef_pose.unsqueeze(-1).inverse() @ targets
    return torch.cat([rel.translation, matrix_to_rot6d(rel.rotation), gripper.to(rel.translation.dtype)], -1)


def relative_to_poses(relative: Tensor) -> tuple[SE3, Tensor]:
    """Split ``(..., K, 10)`` relative actions into relative poses ``SE3 (..., K)`` and gripper ``(..., K, 1)``.

    The 6D rotation need not be orthonormal (a network's output): Gram-Schmidt projects it onto SO(3).
    """
    _check_last(relative, ACTION_DIM, "relative")
    rotation = rot6d_to_matrix(relative[..., ROTATION])
    return SE3.unchecked(rotation, relative[..., TRANSLATION]), relative[..., GRIPPER]


def relative_to_absolute(eef_pose: SE3, relative: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """End-effector-relative 10-vectors -> absolute world-frame targets.

    Args:
        eef_pose: ``P_t``, batch shape ``(...)``.
        relative: ``(..., K, 10)``.

    Returns:
        ``(target_pos (..., K, 3), target_quat_wxyz (..., K, 4), gripper (..., K, 1))`` of ``P_t @ T_rel[k]``.
    """
    if not isinstance(eef_pose, SE3):
        raise TypeError(f"eef_pose: expected an SE3, got {type(eef_pose).__name__}")
    rel, gripper = relative_to_poses(relative)
    absolute = eef_pose.unsqueeze(-1) @ rel
    pos, quat = absolute.to_pos_quat_wxyz()
    return pos, quat, gripper


def absolute_to_vectors(target_pos: Tensor, target_quat_wxyz: Tensor, gripper: Tensor) -> Tensor:
    """Absolute world-frame targets as 10-vectors for policies that regress them directly (bc, RAVEN-abs,
    Diffusion Policy): ``(..., 3)``, ``(..., 4)`` (renormalized), ``(..., 1)`` -> ``(..., 10)`` =
    (position, 6D rotation, gripper)."""
    _check_last(target_pos, 3, "target_pos")
    _check_last(target_quat_wxyz, 4, "target_quat_wxyz")
    _check_last(gripper, 1, "gripper")
    from geotok.groups import quat_wxyz_to_matrix

    q = target_quat_wxyz / target_quat_wxyz.norm(dim=-1, keepdim=True)
    rot = matrix_to_rot6d(quat_wxyz_to_matrix(q.to(target_pos.dtype)))
    return torch.cat([target_pos, rot, gripper.to(target_pos.dtype)], -1)


def vectors_to_absolute(vectors: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Inverse of :func:`absolute_to_vectors`: ``(..., 10)`` -> ``(target_pos (..., 3), target_quat_wxyz (..., 4),
    gripper (..., 1))``; the 6D part is projected onto SO(3) by Gram-Schmidt."""
    _check_last(vectors, ACTION_DIM, "vectors")
    from geotok.groups import matrix_to_quat_wxyz

    quat = matrix_to_quat_wxyz(rot6d_to_matrix(vectors[..., ROTATION]))
    return vectors[..., TRANSLATION], quat, vectors[..., GRIPPER]
