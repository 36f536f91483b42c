"""Pure functions on rotations: conversions, exp/log, geodesic angle, projection, sampling, slerp, means.

Conventions (see :doc:`/conventions`):

* Rotation matrices act on column vectors from the left: ``y = R @ x``.
* Quaternion component order is always in the function name: ``quat_wxyz_*`` is
  ``(w, x, y, z)`` (scalar first, like MuJoCo/robosuite's ``eef_quat_wxyz`` fields here),
  ``quat_xyzw_*`` is ``(x, y, z, w)`` (scalar last, like scipy and ROS).
  Conversions *to* quaternions return the representative with ``w >= 0`` (scipy's canonical
  form: where ``w == 0``, the first non-zero of ``x, y, z`` is positive).
* A rotation vector (axis-angle) ``w`` is ``so3_log(R)``; its angle ``|w|`` lies in ``[0, pi]``.
* The 6D representation (Zhou et al. 2019) is the first two *columns* of ``R``,
  ``[R[:, 0], R[:, 1]]``, mapped back to SO(3) by Gram-Schmidt.
* Euler angles follow :class:`scipy.spatial.transform.Rotation`: ``"XYZ"`` (uppercase) is
  intrinsic, ``"xyz"`` (lowercase) extrinsic, radians.

Every function is batched over leading dimensions, works in float32 and float64 on any device,
and is differentiable with finite gradients everywhere, including the identity and angles
near pi (small-angle Taylor expansions, "safe where": both branches of every
:func:`torch.where` are evaluated on safe inputs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from geotok.groups.validation import (
    check_finite,
    check_rotation_matrix,
    check_shape,
    check_tensor,
    check_unit_quaternion,
    det3,
)

__all__ = [
    "chordal_mean",
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "quat_xyzw_to_matrix",
    "matrix_to_quat_xyzw",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "quat_wxyz_multiply",
    "quat_wxyz_conjugate",
    "quat_wxyz_canonical",
    "quat_wxyz_to_rotvec",
    "rotvec_to_quat_wxyz",
    "so3_hat",
    "so3_vee",
    "so3_exp",
    "so3_log",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "euler_to_matrix",
    "matrix_to_euler",
    "geodesic_angle",
    "project_to_so3",
    "random_rotation",
    "random_quat_wxyz",
    "slerp",
]

ShapeLike = int | Sequence[int] | torch.Size


# ----------------------------------------------------------------------------------------------
# numerics helpers
# ----------------------------------------------------------------------------------------------


def _safe_sqrt(x: Tensor) -> Tensor:
    """``sqrt(max(x, 0))`` with a zero (not infinite) gradient at and below 0."""
    tiny = torch.finfo(x.dtype).tiny
    positive = x > tiny
    return torch.where(positive, torch.sqrt(torch.where(positive, x, torch.ones_like(x))), torch.zeros_like(x))


def _safe_norm(x: Tensor, dim: int = -1) -> Tensor:
    """Euclidean norm over ``dim`` with a zero gradient at 0 (instead of NaN)."""
    return _safe_sqrt((x * x).sum(dim))


def _series_threshold2(dtype: torch.dtype) -> float:
    """theta^2 below which the cancellation-prone coefficients use their Taylor series."""
    return 0.09 if dtype == torch.float64 else 1.0


def _taylor_where(theta2: Tensor, thresh2: float, taylor, exact) -> Tensor:
    """``taylor(theta2)`` where ``theta2 < thresh2`` else ``exact(theta2)``, both on safe inputs."""
    small = theta2 < thresh2
    safe = torch.where(small, torch.full_like(theta2, max(thresh2, 1.0)), theta2)
    return torch.where(small, taylor(theta2), exact(safe))


def _sinc(theta2: Tensor) -> Tensor:
    """``sin(theta) / theta`` as a function of ``theta^2``."""

    def taylor(x: Tensor) -> Tensor:
        return 1 - x / 6 * (1 - x / 20 * (1 - x / 42))

    def exact(x: Tensor) -> Tensor:
        th = torch.sqrt(x)
        return torch.sin(th) / th

    return _taylor_where(theta2, 1e-4, taylor, exact)


def _one_minus_cos_over_t2(theta2: Tensor) -> Tensor:
    """``(1 - cos(theta)) / theta^2 = 0.5 * (sin(theta/2) / (theta/2))^2`` (no cancellation)."""
    s = _sinc(theta2 / 4)
    return 0.5 * s * s


def _t_minus_sin_over_t3(theta2: Tensor) -> Tensor:
    """``(theta - sin(theta)) / theta^3``."""

    def taylor(x: Tensor) -> Tensor:
        return (1 / 6) - x * (1 / 120 - x * (1 / 5040 - x * (1 / 362880 - x / 39916800)))

    def exact(x: Tensor) -> Tensor:
        th = torch.sqrt(x)
        return (th - torch.sin(th)) / (x * th)

    return _taylor_where(theta2, _series_threshold2(theta2.dtype), taylor, exact)


def _vinv_coeff(theta2: Tensor) -> Tensor:
    """``(1 - (theta/2) cot(theta/2)) / theta^2``, the K^2 coefficient of V^-1 (theta < 2 pi)."""

    def taylor(x: Tensor) -> Tensor:
        return (1 / 12) + x * (
            1 / 720 + x * (1 / 30240 + x * (1 / 1209600 + x * (1 / 47900160 + x * (1 / 1892437580.3183792 + x / 74724249600))))
        )

    def exact(x: Tensor) -> Tensor:
        half = 0.5 * torch.sqrt(x)
        return (1 - half * torch.cos(half) / torch.sin(half)) / x

    return _taylor_where(theta2, _series_threshold2(theta2.dtype), taylor, exact)


def _as_shape(shape: ShapeLike) -> tuple[int, ...]:
    if isinstance(shape, int):
        return (shape,)
    return tuple(int(s) for s in shape)


def _check_vec(x: Tensor, name: str, n: int) -> None:
    check_tensor(x, name)
    check_shape(x, name, (n,))


def _check_mat(R: Tensor, name: str) -> None:
    check_tensor(R, name)
    check_shape(R, name, (3, 3))


# ----------------------------------------------------------------------------------------------
# quaternions
# ----------------------------------------------------------------------------------------------


def quat_wxyz_to_xyzw(q: Tensor) -> Tensor:
    """Reorder ``(w, x, y, z)`` to ``(x, y, z, w)``.

    Args:
        q: quaternions, shape ``(..., 4)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_vec(q, "q", 4)
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def quat_xyzw_to_wxyz(q: Tensor) -> Tensor:
    """Reorder ``(x, y, z, w)`` to ``(w, x, y, z)``.

    Args:
        q: quaternions, shape ``(..., 4)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_vec(q, "q", 4)
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)


def _canonical_sign(q: Tensor) -> Tensor:
    """``+-1`` of shape ``(..., 1)`` making the first non-zero component of ``q`` positive.

    For ``(w, x, y, z)`` this is scipy's canonical form (``as_quat(canonical=True)``): ``w > 0``,
    or, where ``w == 0`` (angle pi), ``x > 0``, or ``x == 0`` and ``y > 0``, and so on.
    """
    nonzero = q != 0
    first = nonzero.to(torch.uint8).argmax(dim=-1, keepdim=True)  # index of the first True (0 if none)
    lead = torch.gather(q, -1, first)
    return torch.where(lead < 0, -torch.ones_like(lead), torch.ones_like(lead))


def quat_wxyz_canonical(q: Tensor) -> Tensor:
    """The representative of ``+-q`` with ``w > 0``; where ``w == 0``, the first non-zero of ``x, y, z`` is positive.

    This is scipy's canonical form (``Rotation.as_quat(canonical=True)``) and the one every
    conversion to quaternions in geotok returns, so the sign is unique even for rotations by pi.

    Args:
        q: quaternions ``(w, x, y, z)``, shape ``(..., 4)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_vec(q, "q", 4)
    return q * _canonical_sign(q)


def quat_wxyz_multiply(q1: Tensor, q2: Tensor) -> Tensor:
    """Hamilton product ``q1 * q2`` (the rotation ``q2`` followed by ``q1``).

    ``quat_wxyz_to_matrix(quat_wxyz_multiply(q1, q2)) == quat_wxyz_to_matrix(q1) @ quat_wxyz_to_matrix(q2)``.
    No canonicalization of the sign is applied.

    Args:
        q1: quaternions ``(w, x, y, z)``, shape ``(..., 4)``.
        q2: quaternions ``(w, x, y, z)``, shape ``(..., 4)``; batch dims broadcast with ``q1``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_vec(q1, "q1", 4)
    _check_vec(q2, "q2", 4)
    w1, v1 = q1[..., :1], q1[..., 1:]
    w2, v2 = q2[..., :1], q2[..., 1:]
    v1b, v2b = torch.broadcast_tensors(v1, v2)
    w = w1 * w2 - (v1 * v2).sum(-1, keepdim=True)
    v = w1 * v2 + w2 * v1 + torch.linalg.cross(v1b, v2b, dim=-1)
    return torch.cat([w, v], dim=-1)


def quat_wxyz_conjugate(q: Tensor) -> Tensor:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion.

    Args:
        q: quaternions ``(w, x, y, z)``, shape ``(..., 4)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_vec(q, "q", 4)
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def _quat_wxyz_to_matrix(q: Tensor) -> Tensor:
    w, x, y, z = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - s * (yy + zz), s * (xy - wz), s * (xz + wy),
        s * (xy + wz), 1 - s * (xx + zz), s * (yz - wx),
        s * (xz - wy), s * (yz + wx), 1 - s * (xx + yy),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def quat_wxyz_to_matrix(q: Tensor, *, validate: bool = True) -> Tensor:
    """Rotation matrices from unit quaternions ``(w, x, y, z)``.

    The formula divides by ``|q|^2``, so it is the rotation of ``q / |q|`` (and its gradient is
    tangent to the unit sphere).

    Args:
        q: quaternions ``(w, x, y, z)``, shape ``(..., 4)``.
        validate: check shape, finiteness and unit norm (within
            :func:`~geotok.groups.validation.quaternion_tolerance`).

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.

    Raises:
        ValueError: if ``validate`` and ``q`` is not a batch of finite unit quaternions.
    """
    if validate:
        check_unit_quaternion(q, "q")
    else:
        _check_vec(q, "q", 4)
    return _quat_wxyz_to_matrix(q)


def quat_xyzw_to_matrix(q: Tensor, *, validate: bool = True) -> Tensor:
    """Rotation matrices from unit quaternions ``(x, y, z, w)`` (scipy's order).

    Args:
        q: quaternions ``(x, y, z, w)``, shape ``(..., 4)``.
        validate: check shape, finiteness and unit norm.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    if validate:
        check_unit_quaternion(q, "q")
    else:
        _check_vec(q, "q", 4)
    return _quat_wxyz_to_matrix(torch.cat([q[..., 3:], q[..., :3]], dim=-1))


def _matrix_to_quat_wxyz(R: Tensor) -> Tensor:
    """Shepperd's method: pick the largest of 4|w|^2, 4|x|^2, 4|y|^2, 4|z|^2 (always >= 1)."""
    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    four_sq = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1
    ).clamp_min(0)  # (..., 4) = 4 * (w^2, x^2, y^2, z^2)
    two_abs = _safe_sqrt(four_sq)  # 2 |q_i|
    cand = torch.stack(
        [
            torch.stack([four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, four_sq[..., 1], m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, four_sq[..., 2], m12 + m21], dim=-1),
            torch.stack([m10 - m01, m20 + m02, m21 + m12, four_sq[..., 3]], dim=-1),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4)
    # the chosen candidate has two_abs >= 1; the floor only keeps the others finite
    cand = cand / (2 * two_abs.clamp_min(0.1)).unsqueeze(-1)
    idx = four_sq.argmax(dim=-1, keepdim=True)  # (..., 1)
    q = torch.gather(cand, -2, idx.unsqueeze(-1).expand(idx.shape[:-1] + (1, 4))).squeeze(-2)
    q = q * _canonical_sign(q)
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def matrix_to_quat_wxyz(R: Tensor) -> Tensor:
    """Unit quaternions ``(w, x, y, z)`` with ``w >= 0`` from rotation matrices.

    Uses Shepperd's largest-diagonal branch, accurate for every angle including pi. The sign is
    that of :func:`quat_wxyz_canonical` (scipy's canonical form): for an angle of exactly pi
    (``w = 0``) the first non-zero of ``x, y, z`` is positive. Near pi the sign of ``w`` decides,
    so the quaternion (like any continuous-looking parametrization) jumps between ``q`` and
    ``-q`` there: compare quaternions up to sign, or compare rotations.

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_mat(R, "R")
    return _matrix_to_quat_wxyz(R)


def matrix_to_quat_xyzw(R: Tensor) -> Tensor:
    """Unit quaternions ``(x, y, z, w)`` with ``w >= 0`` from rotation matrices (sign as in :func:`matrix_to_quat_wxyz`).

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_mat(R, "R")
    q = _matrix_to_quat_wxyz(R)
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def _quat_wxyz_to_rotvec(q: Tensor) -> Tensor:
    q = quat_wxyz_canonical(q)
    w, v = q[..., 0], q[..., 1:]
    n2 = (v * v).sum(-1)

    small = n2 < 1e-6
    w_safe = torch.where(small, w, torch.ones_like(w))  # w ~ 1 where n is small

    def taylor(x: Tensor) -> Tensor:  # 2 atan(n / w) / n for small n, x = n^2
        r = x / (w_safe * w_safe)
        return (2 / w_safe) * (1 - r * (1 / 3 - r * (1 / 5 - r / 7)))

    def exact(x: Tensor) -> Tensor:
        n = torch.sqrt(x)
        return 2 * torch.atan2(n, w) / n

    safe = torch.where(small, torch.ones_like(n2), n2)
    factor = torch.where(small, taylor(n2), exact(safe))
    return factor.unsqueeze(-1) * v


def quat_wxyz_to_rotvec(q: Tensor) -> Tensor:
    """Rotation vectors (axis * angle, angle in ``[0, pi]``) from unit quaternions ``(w, x, y, z)``.

    Args:
        q: unit quaternions, shape ``(..., 4)``.

    Returns:
        Tensor of shape ``(..., 3)``.
    """
    _check_vec(q, "q", 4)
    return _quat_wxyz_to_rotvec(q / torch.linalg.vector_norm(q, dim=-1, keepdim=True))


def rotvec_to_quat_wxyz(rotvec: Tensor) -> Tensor:
    """Unit quaternions ``(w, x, y, z)`` from rotation vectors (``w >= 0`` when ``|rotvec| <= pi``).

    Args:
        rotvec: rotation vectors, shape ``(..., 3)``.

    Returns:
        Tensor of shape ``(..., 4)``.
    """
    _check_vec(rotvec, "rotvec", 3)
    theta2 = (rotvec * rotvec).sum(-1)
    half_sinc = 0.5 * _sinc(theta2 / 4)  # sin(theta/2) / theta
    w = torch.cos(0.5 * _safe_sqrt(theta2))
    return torch.cat([w.unsqueeze(-1), half_sinc.unsqueeze(-1) * rotvec], dim=-1)


# ----------------------------------------------------------------------------------------------
# exp / log
# ----------------------------------------------------------------------------------------------


def so3_hat(w: Tensor) -> Tensor:
    """Skew-symmetric matrices ``[w]_x`` with ``[w]_x @ v = cross(w, v)``.

    Args:
        w: vectors, shape ``(..., 3)``.

    Returns:
        Tensor of shape ``(..., 3, 3)``.
    """
    _check_vec(w, "w", 3)
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(w.shape[:-1] + (3, 3))


def so3_vee(K: Tensor) -> Tensor:
    """Inverse of :func:`so3_hat`, applied to the skew-symmetric part ``(K - K^T) / 2``.

    Args:
        K: matrices, shape ``(..., 3, 3)``.

    Returns:
        Tensor of shape ``(..., 3)``.
    """
    _check_mat(K, "K")
    return 0.5 * torch.stack(
        [K[..., 2, 1] - K[..., 1, 2], K[..., 0, 2] - K[..., 2, 0], K[..., 1, 0] - K[..., 0, 1]], dim=-1
    )


def so3_exp(rotvec: Tensor) -> Tensor:
    """Exponential map: rotation matrices from rotation vectors (Rodrigues' formula).

    ``R = I + A K + B K^2`` with ``K = hat(rotvec)``, ``A = sin(t)/t``, ``B = (1 - cos t)/t^2``,
    evaluated without cancellation and with Taylor series near ``t = 0``.

    Args:
        rotvec: rotation vectors (axis * angle), shape ``(..., 3)``; any angle is accepted.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    _check_vec(rotvec, "rotvec", 3)
    theta2 = (rotvec * rotvec).sum(-1)
    A = _sinc(theta2)[..., None, None]
    B = _one_minus_cos_over_t2(theta2)[..., None, None]
    K = so3_hat(rotvec)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + A * K + B * (K @ K)


def so3_log(R: Tensor) -> Tensor:
    """Logarithm map: rotation vectors (angle in ``[0, pi]``) from rotation matrices.

    Computed through the quaternion of ``R`` (Shepperd's method) and
    ``2 atan2(|v|, w) v / |v|``, which is accurate at every angle including pi and has finite
    gradients at the identity (Taylor series). At exactly pi, ``w`` and ``-w`` are the same
    rotation; the one returned has its first non-zero component positive (as scipy's
    ``as_rotvec``).

    Accuracy: in float64 ``so3_exp(so3_log(R))`` reproduces ``R`` to about ``1e-15`` and
    ``so3_log(so3_exp(w)) = w`` to about ``1e-15`` for every angle below pi (measured down to
    ``pi - 1e-9``). In float32 both hold to about ``1e-6`` (absolute) at every angle; an angle
    within about ``1e-7`` of pi is not distinguishable from pi in float32 (``float32(pi)`` itself is
    ``9e-8`` above pi), so there the axis may come back with either sign.

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.

    Returns:
        Rotation vectors, shape ``(..., 3)``.
    """
    _check_mat(R, "R")
    return _quat_wxyz_to_rotvec(_matrix_to_quat_wxyz(R))


rotvec_to_matrix = so3_exp
"""Alias of :func:`so3_exp`."""

matrix_to_rotvec = so3_log
"""Alias of :func:`so3_log`."""


# ----------------------------------------------------------------------------------------------
# 6D
# ----------------------------------------------------------------------------------------------


def rot6d_to_matrix(d6: Tensor, eps: float = 1e-12) -> Tensor:
    """Rotation matrices from the 6D representation by Gram-Schmidt (Zhou et al. 2019).

    ``d6 = [a1, a2]``: ``b1 = a1 / |a1|``, ``b2`` = normalized part of ``a2`` orthogonal to ``b1``,
    ``b3 = b1 x b2``; the result has *columns* ``b1, b2, b3``.

    Args:
        d6: shape ``(..., 6)``; the two 3-vectors must be non-zero and not parallel.
        eps: floor on the norms (keeps degenerate inputs finite).

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    _check_vec(d6, "d6", 6)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True).clamp_min(eps)
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = u2 / torch.linalg.vector_norm(u2, dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: Tensor) -> Tensor:
    """The 6D representation: the first two columns of ``R``, ``[R[..., :, 0], R[..., :, 1]]``.

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.

    Returns:
        Tensor of shape ``(..., 6)``.
    """
    _check_mat(R, "R")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


# ----------------------------------------------------------------------------------------------
# Euler angles (scipy semantics)
# ----------------------------------------------------------------------------------------------


def _parse_euler_seq(seq: str) -> tuple[list[int], bool]:
    if not isinstance(seq, str):
        raise TypeError(f"seq: expected a str such as 'xyz' or 'ZYX', got {type(seq).__name__}")
    if len(seq) != 3 or not (set(seq) <= set("xyz") or set(seq) <= set("XYZ")):
        raise ValueError(
            f"seq: expected 3 axes from 'xyz' (extrinsic) or from 'XYZ' (intrinsic), not mixed, got {seq!r}"
        )
    if seq[0] == seq[1] or seq[1] == seq[2]:
        raise ValueError(f"seq: expected no axis twice in a row, got {seq!r}")
    return ["xyz".index(c) for c in seq.lower()], seq.isupper()


def _axis_rotation(axis: int, angle: Tensor) -> Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, one = torch.zeros_like(angle), torch.ones_like(angle)
    if axis == 0:
        m = [one, o, o, o, c, -s, o, s, c]
    elif axis == 1:
        m = [c, o, s, o, one, o, -s, o, c]
    else:
        m = [c, -s, o, s, c, o, o, o, one]
    return torch.stack(m, dim=-1).reshape(angle.shape + (3, 3))


def euler_to_matrix(angles: Tensor, seq: str) -> Tensor:
    """Rotation matrices from Euler angles with scipy's semantics.

    ``euler_to_matrix(a, "XYZ") == Rx(a0) @ Ry(a1) @ Rz(a2)`` (intrinsic, uppercase) and
    ``euler_to_matrix(a, "xyz") == Rz(a2) @ Ry(a1) @ Rx(a0)`` (extrinsic, lowercase), matching
    ``scipy.spatial.transform.Rotation.from_euler(seq, a).as_matrix()``.

    Args:
        angles: radians, shape ``(..., 3)``.
        seq: three axes, all from ``"xyz"`` or all from ``"XYZ"``, no axis repeated consecutively.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    axes, intrinsic = _parse_euler_seq(seq)
    _check_vec(angles, "angles", 3)
    mats = [_axis_rotation(ax, angles[..., i]) for i, ax in enumerate(axes)]
    if intrinsic:
        return mats[0] @ mats[1] @ mats[2]
    return mats[2] @ mats[1] @ mats[0]


def _safe_hypot(a: Tensor, b: Tensor) -> Tensor:
    return _safe_sqrt(a * a + b * b)


def _safe_atan2(y: Tensor, x: Tensor) -> Tensor:
    """``atan2(y, x)`` with the same values, but a zero (not NaN) gradient at ``x = y = 0``."""
    zero = (x == 0) & (y == 0)
    safe = torch.atan2(torch.where(zero, torch.zeros_like(y), y), torch.where(zero, torch.ones_like(x), x))
    return torch.where(zero, torch.atan2(y, x).detach(), safe)


def matrix_to_euler(R: Tensor, seq: str) -> Tensor:
    """Euler angles (radians, each in ``[-pi, pi]``) from rotation matrices, with scipy's semantics.

    The algorithm is the quaternion-based one of Bernardes & Viollet (2022) that scipy uses, so
    the results match ``Rotation.from_matrix(R).as_euler(seq)``, including gimbal lock (middle
    angle 0 or pi for proper Euler sequences, +-pi/2 for Tait-Bryan ones) where the third angle
    is set to zero. Unlike scipy, no warning is emitted.

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.
        seq: three axes, all from ``"xyz"`` (extrinsic) or all from ``"XYZ"`` (intrinsic).

    Returns:
        Tensor of shape ``(..., 3)``.
    """
    axes, intrinsic = _parse_euler_seq(seq)
    _check_mat(R, "R")
    extrinsic = not intrinsic
    qw = _matrix_to_quat_wxyz(R)
    quat = torch.cat([qw[..., 1:], qw[..., :1]], dim=-1)  # xyzw, as in scipy
    i, j, k = axes if extrinsic else axes[::-1]
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    if symmetric:
        a, b, c, d = quat[..., 3], quat[..., i], quat[..., j], quat[..., k] * sign
    else:
        a = quat[..., 3] - quat[..., j]
        b = quat[..., i] + quat[..., k] * sign
        c = quat[..., j] + quat[..., 3]
        d = quat[..., k] * sign - quat[..., i]
    eps = 1e-7
    half_sum = _safe_atan2(b, a)
    half_diff = _safe_atan2(d, c)
    mid = 2 * _safe_atan2(_safe_hypot(c, d), _safe_hypot(a, b))
    case1 = mid.abs() <= eps
    case2 = (mid - math.pi).abs() <= eps
    case0 = ~(case1 | case2)
    zero = torch.zeros_like(mid)
    a0 = torch.where(case1, 2 * half_sum, 2 * half_diff * (-1 if extrinsic else 1))
    ang = [a0, mid, zero]
    first, third = (0, 2) if extrinsic else (2, 0)
    ang[first] = torch.where(case0, half_sum - half_diff, ang[first])
    a3 = torch.where(case0, half_sum + half_diff, ang[third])
    if not symmetric:
        a3 = a3 * sign
        ang[1] = ang[1] - math.pi / 2
    ang[third] = a3
    out = torch.stack(ang, dim=-1)
    return torch.remainder(out + math.pi, 2 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------------
# metric, projection, sampling, interpolation
# ----------------------------------------------------------------------------------------------


def geodesic_angle(R1: Tensor, R2: Tensor) -> Tensor:
    """Angle in ``[0, pi]`` of the relative rotation ``R1^T R2`` (the geodesic distance on SO(3)).

    Computed as ``atan2(|vee(M - M^T)| / 2, (tr M - 1) / 2)`` with ``M = R1^T R2``, accurate near
    0 and near pi (unlike ``acos``); the gradient is finite everywhere (zero at exactly 0 and pi,
    where the distance is not differentiable).

    Args:
        R1: rotation matrices, shape ``(..., 3, 3)``.
        R2: rotation matrices, shape ``(..., 3, 3)``; batch dims broadcast with ``R1``.

    Returns:
        Angles in radians, shape ``(...)``.
    """
    _check_mat(R1, "R1")
    _check_mat(R2, "R2")
    M = R1.transpose(-1, -2) @ R2
    s = _safe_norm(so3_vee(M))
    c = 0.5 * (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1)
    return torch.atan2(s, c)


class _ProjectToSO3(torch.autograd.Function):
    """SVD projection with the stable polar-factor backward (denominators s_i + s_j)."""

    @staticmethod
    def forward(ctx, M: Tensor) -> Tensor:  # type: ignore[override]
        U, S, Vh = torch.linalg.svd(M)
        d = torch.sign(det3(U @ Vh))
        d = torch.where(d == 0, torch.ones_like(d), d)
        ones = torch.ones_like(d)
        D = torch.stack([ones, ones, d], dim=-1)  # (..., 3)
        R = (U * D.unsqueeze(-2)) @ Vh
        ctx.save_for_backward(R, Vh, S * D)
        return R

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, G: Tensor) -> Tensor:  # type: ignore[override]
        R, Vh, lam = ctx.saved_tensors
        V = Vh.transpose(-1, -2)
        H = Vh @ R.transpose(-1, -2) @ G @ V
        den = lam.unsqueeze(-1) + lam.unsqueeze(-2)
        ok = den.abs() > torch.finfo(den.dtype).eps
        F = torch.where(ok, 1 / torch.where(ok, den, torch.ones_like(den)), torch.zeros_like(den))
        inner = (H - H.transpose(-1, -2)) * F
        return R @ V @ inner @ Vh


def project_to_so3(M: Tensor) -> Tensor:
    """The rotation closest to ``M`` in Frobenius norm: ``U diag(1, 1, det(U V^T)) V^T`` from the SVD.

    Gradients use the polar-factor formula, which stays finite when singular values repeat
    (e.g. when ``M`` already is a rotation), unlike a plain SVD backward. The projection is not
    unique when the two smallest signed singular values cancel (a rank-deficient ``M``).

    Args:
        M: matrices, shape ``(..., 3, 3)``, finite.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)``.
    """
    _check_mat(M, "M")
    check_finite(M, "M")
    if M.numel() == 0:
        return M.clone()
    return _ProjectToSO3.apply(M)


def random_quat_wxyz(
    shape: ShapeLike = (),
    generator: torch.Generator | None = None,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Haar-uniform random unit quaternions ``(w, x, y, z)`` in canonical form (``w >= 0``; normalized Gaussians).

    Args:
        shape: batch shape.
        generator: optional :class:`torch.Generator` (its device is used for sampling).
        dtype: floating dtype (default: torch's default dtype).
        device: output device.

    Returns:
        Tensor of shape ``(*shape, 4)``.
    """
    shape = _as_shape(shape)
    dtype = dtype or torch.get_default_dtype()
    gen_device = generator.device if generator is not None else device
    q = torch.randn(shape + (4,), generator=generator, dtype=dtype, device=gen_device)
    n = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    # a zero draw has probability 0; map it to the identity anyway
    q = torch.where(n > 0, q / torch.where(n > 0, n, torch.ones_like(n)), torch.tensor([1.0, 0, 0, 0], dtype=dtype, device=q.device))
    q = quat_wxyz_canonical(q)
    return q.to(device) if device is not None else q


def random_rotation(
    shape: ShapeLike = (),
    generator: torch.Generator | None = None,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Haar-uniform random rotation matrices.

    Args:
        shape: batch shape.
        generator: optional :class:`torch.Generator` for reproducible draws.
        dtype: floating dtype (default: torch's default dtype).
        device: output device.

    Returns:
        Rotation matrices, shape ``(*shape, 3, 3)``.
    """
    q = random_quat_wxyz(shape, generator=generator, dtype=dtype, device=device)
    return _quat_wxyz_to_matrix(q)


def slerp(R0: Tensor, R1: Tensor, t: Tensor | float) -> Tensor:
    """Geodesic interpolation ``R0 @ exp(t * log(R0^T R1))``.

    ``t = 0`` gives ``R0``, ``t = 1`` gives ``R1``; for a relative angle of exactly pi the
    direction of travel is the one :func:`so3_log` picks.

    Args:
        R0: rotation matrices, shape ``(..., 3, 3)``.
        R1: rotation matrices, shape ``(..., 3, 3)``.
        t: interpolation parameter, a float or a tensor broadcastable to the batch shape ``(...)``.

    Returns:
        Rotation matrices, shape ``(..., 3, 3)`` (the broadcast batch shape).
    """
    _check_mat(R0, "R0")
    _check_mat(R1, "R1")
    rel = so3_log(R0.transpose(-1, -2) @ R1)
    t = torch.as_tensor(t, dtype=rel.dtype, device=rel.device)
    return R0 @ so3_exp(t.unsqueeze(-1) * rel)


def chordal_mean(R: Tensor, weights: Tensor | None = None) -> Tensor:
    """The weighted chordal L2 mean of rotations: the rotation closest in Frobenius norm to ``sum_i w_i R_i``.

    ``project_to_so3(sum_i w_i R_i / sum_i w_i)`` (Hartley et al., "Rotation averaging", 2013): one batched SVD
    instead of a sequence of slerps. It is bi-invariant, ``mean(A R_i B) = A mean(R_i) B``, so a mean of
    world-frame orientations moves with the world. For rotations within a few degrees of each other it agrees
    with the geodesic (Karcher) mean to third order in their spread; for two rotations with equal weights it is
    their geodesic midpoint. It is not unique when the weighted sum is rank-deficient (e.g. two rotations ``pi``
    apart with equal weights).

    Args:
        R: rotation matrices ``(..., N, 3, 3)``: ``N`` rotations per mean.
        weights: non-negative weights ``(..., N)`` (broadcast over the batch; default: equal), with a positive
            sum per mean; normalised here.

    Returns:
        Rotation matrices ``(..., 3, 3)``.
    """
    check_rotation_matrix(R, "R")
    if R.dim() < 3 or R.shape[-3] == 0:
        raise ValueError(f"R: expected (..., N, 3, 3) with N >= 1 rotations per mean, got shape {tuple(R.shape)}")
    if weights is None:
        return project_to_so3(R.mean(dim=-3))
    check_tensor(weights, "weights")
    check_finite(weights, "weights")
    if weights.shape[-1:] != R.shape[-3:-2]:
        raise ValueError(f"weights: expected (..., N) with N = {R.shape[-3]} (one weight per rotation), got shape "
                         f"{tuple(weights.shape)}")
    if bool((weights < 0).any()):
        raise ValueError("weights: expected non-negative weights")
    total = weights.sum(dim=-1, keepdim=True)
    if bool((total <= 0).any()):
        raise ValueError("weights: expected a positive sum for every mean")
    w = (weights / total).to(R.dtype)
    return project_to_so3((w[..., None, None] * R).sum(dim=-3))
