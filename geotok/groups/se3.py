"""Batched rigid transforms: :class:`SE3`, a plain class over a rotation and a translation tensor.

Conventions (see :doc:`/conventions`): ``SE3(R, t)`` maps a point ``x`` to ``R @ x + t``
(left action, column vectors) and ``(a @ b)(x) = a(b(x))``. The pose of a frame F in the world
W is the F-to-W transform; ``b.relative_to(a) = a.inverse() @ b``. The se(3) twist is ordered
``[v, omega]`` (translational part first).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch import Tensor

from geotok.groups import so3
from geotok.groups.so3 import _one_minus_cos_over_t2, _t_minus_sin_over_t3, _vinv_coeff
from geotok.groups.validation import (
    check_finite,
    check_rotation_matrix,
    check_same_dtype_device,
    check_shape,
    check_tensor,
    check_unit_quaternion,
    rotation_tolerance,
)

__all__ = ["SE3"]

ShapeLike = int | Sequence[int] | torch.Size


def _as_shape(shape: tuple[Any, ...]) -> tuple[int, ...]:
    """Normalize ``*shape`` varargs: ``(2, 3)`` or ``((2, 3),)`` or ``(torch.Size([2, 3]),)``."""
    if len(shape) == 1 and not isinstance(shape[0], int):
        shape = tuple(shape[0])
    return tuple(int(s) for s in shape)


def _rotate(R: Tensor, x: Tensor) -> Tensor:
    """``R @ x`` for rotations ``(*P, 3, 3)`` and vectors ``(*X, 3)`` whose batch shapes broadcast.

    Trailing batch dimensions over which ``R`` is constant (size 1 or absent in ``P``, e.g. one
    pose for ``N`` points) are merged into a single ``(M, 3) @ (3, 3)`` product instead of
    broadcasting ``R`` to every point (which materializes ``M`` copies of it and runs ``M`` tiny
    matrix products, much slower on the CPU).
    """
    P, X = tuple(R.shape[:-2]), tuple(x.shape[:-1])
    n = max(len(P), len(X))
    Pf = (1,) * (n - len(P)) + P
    Xf = (1,) * (n - len(X)) + X
    k = 0
    while k < n and Pf[n - 1 - k] == 1:
        k += 1
    m = 1
    for s in Xf[n - k :]:
        m *= s
    if k == 0 or m <= 1:
        return (R @ x.unsqueeze(-1)).squeeze(-1)
    lead_P, lead_X = Pf[: n - k], Xf[: n - k]
    y = x.reshape(lead_X + (m, 3)) @ R.reshape(lead_P + (3, 3)).transpose(-1, -2)
    return y.reshape(torch.broadcast_shapes(lead_P, lead_X) + Xf[n - k :] + (3,))


def _cross(a: Tensor, b: Tensor) -> Tensor:
    a, b = torch.broadcast_tensors(a, b)
    return torch.linalg.cross(a, b, dim=-1)


def _v_apply(omega: Tensor, v: Tensor) -> Tensor:
    """``V(omega) @ v`` with ``V = I + B K + C K^2`` (the left Jacobian of SO(3))."""
    theta2 = (omega * omega).sum(-1, keepdim=True)
    B = _one_minus_cos_over_t2(theta2)
    C = _t_minus_sin_over_t3(theta2)
    wv = _cross(omega, v)
    return v + B * wv + C * _cross(omega, wv)


def _v_inv_apply(omega: Tensor, t: Tensor) -> Tensor:
    """``V(omega)^-1 @ t`` with ``V^-1 = I - K / 2 + D K^2`` (valid for ``|omega| < 2 pi``)."""
    theta2 = (omega * omega).sum(-1, keepdim=True)
    D = _vinv_coeff(theta2)
    wt = _cross(omega, t)
    return t - 0.5 * wt + D * _cross(omega, wt)


class SE3:
    """A batch of rigid transforms ``x -> R @ x + t`` with batch shape ``(...)``.

    Args:
        rotation: rotation matrices, shape ``(..., 3, 3)``.
        translation: translations, shape ``(..., 3)``; its batch dims broadcast with the rotation's.
        validate: check shapes, dtypes, finiteness, orthonormality (within
            :func:`~geotok.groups.validation.rotation_tolerance`) and ``det = +1``.
            Use :meth:`SE3.unchecked` in hot loops.

    Raises:
        TypeError: if an argument is not a floating tensor or the dtypes differ.
        ValueError: if a shape is wrong, a value is not finite or ``rotation`` is not a rotation.

    Attributes:
        rotation: tensor of shape ``(..., 3, 3)``.
        translation: tensor of shape ``(..., 3)``.

    Example:
        >>> import torch
        >>> from geotok.groups import SE3
        >>> g = SE3.random((4,), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        >>> x = torch.randn(4, 3, dtype=torch.float64)
        >>> bool(torch.allclose(g.inverse().transform_points(g.transform_points(x)), x))
        True
    """

    __slots__ = ("rotation", "translation")

    def __init__(self, rotation: Tensor, translation: Tensor, *, validate: bool = True) -> None:
        if validate:
            check_tensor(rotation, "rotation")
            check_tensor(translation, "translation")
            check_shape(rotation, "rotation", (3, 3))
            check_shape(translation, "translation", (3,))
            check_same_dtype_device(rotation, "rotation", translation, "translation")
            try:
                batch = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
            except RuntimeError:
                raise ValueError(
                    f"rotation batch shape {tuple(rotation.shape[:-2])} and translation batch shape "
                    f"{tuple(translation.shape[:-1])} do not broadcast"
                ) from None
            check_finite(translation, "translation")
            check_rotation_matrix(rotation, "rotation")
        elif rotation.shape[:-2] == translation.shape[:-1]:  # the common case: no broadcasting
            self.rotation = rotation
            self.translation = translation
            return
        else:
            batch = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
        if rotation.shape[:-2] != batch:
            rotation = rotation.expand(batch + (3, 3))
        if translation.shape[:-1] != batch:
            translation = translation.expand(batch + (3,))
        self.rotation: Tensor = rotation
        self.translation: Tensor = translation

    # ------------------------------------------------------------------------------------------
    # construction
    # ------------------------------------------------------------------------------------------

    @classmethod
    def unchecked(cls, rotation: Tensor, translation: Tensor) -> SE3:
        """Build without any validation (for hot loops on trusted tensors).

        Args:
            rotation: shape ``(..., 3, 3)``.
            translation: shape ``(..., 3)``; batch dims broadcast with the rotation's.
        """
        return cls(rotation, translation, validate=False)

    @classmethod
    def identity(
        cls, shape: ShapeLike = (), dtype: torch.dtype | None = None, device: torch.device | str | None = None
    ) -> SE3:
        """Identity transforms of batch shape ``shape``."""
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        dtype = dtype or torch.get_default_dtype()
        R = torch.eye(3, dtype=dtype, device=device).expand(shape + (3, 3)).clone()
        t = torch.zeros(shape + (3,), dtype=dtype, device=device)
        return cls.unchecked(R, t)

    @classmethod
    def random(
        cls,
        shape: ShapeLike = (),
        *,
        generator: torch.Generator | None = None,
        translation_scale: float = 1.0,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> SE3:
        """Random transforms: Haar-uniform rotations and Gaussian translations of std ``translation_scale``.

        Args:
            shape: batch shape.
            generator: optional :class:`torch.Generator` for reproducible draws.
            translation_scale: standard deviation of each translation coordinate.
            dtype: floating dtype (default: torch's default dtype).
            device: output device.
        """
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        dtype = dtype or torch.get_default_dtype()
        R = so3.random_rotation(shape, generator=generator, dtype=dtype, device=device)
        gen_device = generator.device if generator is not None else device
        t = torch.randn(shape + (3,), generator=generator, dtype=dtype, device=gen_device) * translation_scale
        if device is not None:
            t = t.to(device)
        return cls.unchecked(R, t)

    @classmethod
    def from_matrix(cls, matrix: Tensor, *, validate: bool = True) -> SE3:
        """From homogeneous matrices ``[[R, t], [0, 0, 0, 1]]`` of shape ``(..., 4, 4)``.

        Raises:
            ValueError: if ``validate`` and the bottom row is not ``(0, 0, 0, 1)`` or ``R`` is not a rotation.
        """
        check_tensor(matrix, "matrix")
        check_shape(matrix, "matrix", (4, 4))
        if validate:
            check_finite(matrix, "matrix")
            bottom = matrix[..., 3, :].detach()
            want = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=matrix.dtype, device=matrix.device)
            err = (bottom - want).abs().amax() if bottom.numel() else torch.zeros(())
            tol = rotation_tolerance(matrix.dtype)
            if not bool(err <= tol):
                raise ValueError(f"matrix: expected bottom row (0, 0, 0, 1), got a max deviation of {float(err):.3g}")
        return cls(matrix[..., :3, :3], matrix[..., :3, 3], validate=validate)

    def as_matrix(self) -> Tensor:
        """Homogeneous matrices, shape ``(..., 4, 4)``."""
        top = torch.cat([self.rotation, self.translation.unsqueeze(-1)], dim=-1)
        bottom = torch.zeros(self.shape + (1, 4), dtype=self.dtype, device=self.device)
        bottom[..., 0, 3] = 1
        return torch.cat([top, bottom], dim=-2)

    @classmethod
    def from_pos_quat_wxyz(cls, position: Tensor, quat_wxyz: Tensor, *, validate: bool = True) -> SE3:
        """From positions ``(..., 3)`` and unit quaternions ``(w, x, y, z)`` of shape ``(..., 4)``."""
        if validate:
            check_tensor(position, "position")
            check_shape(position, "position", (3,))
            check_finite(position, "position")
            check_unit_quaternion(quat_wxyz, "quat_wxyz")
        R = so3.quat_wxyz_to_matrix(quat_wxyz, validate=False)
        return cls._checked_nonrot(R, position) if validate else cls(R, position, validate=False)

    def to_pos_quat_wxyz(self) -> tuple[Tensor, Tensor]:
        """Positions ``(..., 3)`` and unit quaternions ``(w, x, y, z)`` with ``w >= 0``, shape ``(..., 4)``."""
        return self.translation, so3.matrix_to_quat_wxyz(self.rotation)

    @classmethod
    def from_pos_quat_xyzw(cls, position: Tensor, quat_xyzw: Tensor, *, validate: bool = True) -> SE3:
        """From positions ``(..., 3)`` and unit quaternions ``(x, y, z, w)`` of shape ``(..., 4)``."""
        if validate:
            check_tensor(position, "position")
            check_shape(position, "position", (3,))
            check_finite(position, "position")
            check_unit_quaternion(quat_xyzw, "quat_xyzw")
        R = so3.quat_xyzw_to_matrix(quat_xyzw, validate=False)
        return cls._checked_nonrot(R, position) if validate else cls(R, position, validate=False)

    def to_pos_quat_xyzw(self) -> tuple[Tensor, Tensor]:
        """Positions ``(..., 3)`` and unit quaternions ``(x, y, z, w)`` with ``w >= 0``, shape ``(..., 4)``."""
        return self.translation, so3.matrix_to_quat_xyzw(self.rotation)

    @classmethod
    def from_pos_rotvec(cls, position: Tensor, rotvec: Tensor, *, validate: bool = True) -> SE3:
        """From positions ``(..., 3)`` and rotation vectors (axis * angle) ``(..., 3)``."""
        if validate:
            check_tensor(position, "position")
            check_shape(position, "position", (3,))
            check_finite(position, "position")
            check_tensor(rotvec, "rotvec")
            check_shape(rotvec, "rotvec", (3,))
            check_finite(rotvec, "rotvec")
        R = so3.so3_exp(rotvec)
        return cls._checked_nonrot(R, position) if validate else cls(R, position, validate=False)

    def to_pos_rotvec(self) -> tuple[Tensor, Tensor]:
        """Positions ``(..., 3)`` and rotation vectors ``(..., 3)`` with angle in ``[0, pi]``."""
        return self.translation, so3.so3_log(self.rotation)

    @classmethod
    def _checked_nonrot(cls, R: Tensor, position: Tensor) -> SE3:
        """Build from a rotation known to be valid and a checked position (dtype/broadcast checks only)."""
        check_same_dtype_device(position, "position", R, "quaternion/rotation")
        try:
            torch.broadcast_shapes(R.shape[:-2], position.shape[:-1])
        except RuntimeError:
            raise ValueError(
                f"position batch shape {tuple(position.shape[:-1])} and rotation batch shape "
                f"{tuple(R.shape[:-2])} do not broadcast"
            ) from None
        return cls(R, position, validate=False)

    # ------------------------------------------------------------------------------------------
    # Lie algebra
    # ------------------------------------------------------------------------------------------

    @classmethod
    def exp(cls, twist: Tensor) -> SE3:
        """Exponential map from twists ``[v, omega]`` of shape ``(..., 6)`` (translational part first).

        ``R = so3_exp(omega)``, ``t = V(omega) v`` with ``V`` the left Jacobian of SO(3).
        """
        check_tensor(twist, "twist")
        check_shape(twist, "twist", (6,))
        v, omega = twist[..., :3], twist[..., 3:]
        return cls.unchecked(so3.so3_exp(omega), _v_apply(omega, v))

    def log(self) -> Tensor:
        """Twists ``[v, omega]`` of shape ``(..., 6)`` with ``|omega|`` in ``[0, pi]``; ``SE3.exp(g.log()) == g``."""
        omega = so3.so3_log(self.rotation)
        v = _v_inv_apply(omega, self.translation)
        return torch.cat([v, omega], dim=-1)

    # ------------------------------------------------------------------------------------------
    # group operations and actions
    # ------------------------------------------------------------------------------------------

    def compose(self, other: SE3) -> SE3:
        """``self @ other``: apply ``other`` first, then ``self``. Batch shapes broadcast."""
        if not isinstance(other, SE3):
            raise TypeError(f"other: expected an SE3, got {type(other).__name__}")
        if other.dtype != self.dtype:
            raise TypeError(f"cannot compose SE3 of dtype {self.dtype} with SE3 of dtype {other.dtype}")
        try:
            torch.broadcast_shapes(self.shape, other.shape)
        except RuntimeError:
            raise ValueError(
                f"cannot compose SE3 of batch shape {tuple(self.shape)} with SE3 of batch shape {tuple(other.shape)}: "
                "the batch shapes do not broadcast (they are aligned on the right, like torch tensors)"
            ) from None
        R = self.rotation @ other.rotation
        t = _rotate(self.rotation, other.translation) + self.translation
        return SE3.unchecked(R, t)

    def __matmul__(self, other: object) -> SE3:
        """``a @ b``: composition, ``(a @ b)(x) == a(b(x))``; batch shapes broadcast."""
        if not isinstance(other, SE3):
            return NotImplemented
        return self.compose(other)

    def __rmatmul__(self, other: object) -> Any:
        raise TypeError(
            f"unsupported operand for @: {type(other).__name__} @ SE3; use SE3 @ SE3, "
            "g.transform_points(x) or g.transform_vectors(v)"
        )

    def inverse(self) -> SE3:
        """The inverse transforms ``x -> R^T (x - t)``."""
        Rt = self.rotation.transpose(-1, -2)
        return SE3.unchecked(Rt, -_rotate(Rt, self.translation))

    def relative_to(self, other: SE3) -> SE3:
        """``other.inverse() @ self``: this pose expressed in the frame of ``other``."""
        if not isinstance(other, SE3):
            raise TypeError(f"other: expected an SE3, got {type(other).__name__}")
        return other.inverse() @ self

    def _check_vectors(self, x: Tensor, name: str) -> None:
        check_tensor(x, name)
        check_shape(x, name, (3,))
        if x.dtype != self.dtype:
            raise TypeError(f"{name}: expected the SE3's dtype {self.dtype}, got {x.dtype}")
        try:
            torch.broadcast_shapes(self.shape, x.shape[:-1])
        except RuntimeError:
            raise ValueError(
                f"{name} of shape {tuple(x.shape)} has batch shape {tuple(x.shape[:-1])}, which does not broadcast "
                f"with the SE3's batch shape {tuple(self.shape)} (torch broadcasting aligns trailing dimensions; "
                f"for one pose per leading entry and several {name} each, unsqueeze the pose, e.g. g.unsqueeze(-1))"
            ) from None

    def transform_points(self, points: Tensor) -> Tensor:
        """``R @ x + t`` for points of shape ``(..., 3)``.

        The batch shapes broadcast like torch tensors, *aligned on the right*: an SE3 of shape
        ``()`` moves every point, one of shape ``(B,)`` with points ``(B, 3)`` moves point ``b`` by
        pose ``b``. To move ``N`` points per pose, points ``(B, N, 3)``, unsqueeze the pose:
        ``g.unsqueeze(-1).transform_points(x)`` (shape ``(B, 1)``); ``g.transform_points(x)`` would
        align ``B`` with ``N`` (an error if they differ, a silent mix-up if they are equal).

        Args:
            points: shape ``(..., 3)``, the SE3's dtype.

        Returns:
            Tensor of shape ``broadcast(shape, points.shape[:-1]) + (3,)``.

        Raises:
            ValueError: if the batch shapes do not broadcast or the last dimension is not 3.
            TypeError: if the dtype differs from the SE3's.
        """
        self._check_vectors(points, "points")
        return _rotate(self.rotation, points) + self.translation

    def transform_vectors(self, vectors: Tensor) -> Tensor:
        """``R @ v`` (no translation) for vectors of shape ``(..., 3)``; broadcasting as in :meth:`transform_points`.

        Args:
            vectors: shape ``(..., 3)``, the SE3's dtype.

        Returns:
            Tensor of shape ``broadcast(shape, vectors.shape[:-1]) + (3,)``.
        """
        self._check_vectors(vectors, "vectors")
        return _rotate(self.rotation, vectors)

    def interpolate(self, other: SE3, t: Tensor | float) -> SE3:
        """Slerp of the rotations and linear interpolation of the translations.

        Args:
            other: the end point (``t = 1``); batch shapes broadcast.
            t: a float or a tensor broadcastable to the batch shape.
        """
        if not isinstance(other, SE3):
            raise TypeError(f"other: expected an SE3, got {type(other).__name__}")
        R = so3.slerp(self.rotation, other.rotation, t)
        tt = torch.as_tensor(t, dtype=self.dtype, device=self.device).unsqueeze(-1)
        trans = self.translation + tt * (other.translation - self.translation)
        return SE3.unchecked(R, trans)

    # ------------------------------------------------------------------------------------------
    # tensor-like properties and shape manipulation
    # ------------------------------------------------------------------------------------------

    @property
    def shape(self) -> torch.Size:
        """Batch shape ``(...)``."""
        return self.translation.shape[:-1]

    @property
    def ndim(self) -> int:
        """Number of batch dimensions."""
        return self.translation.ndim - 1

    def dim(self) -> int:
        """Number of batch dimensions (like :meth:`torch.Tensor.dim`)."""
        return self.ndim

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of both tensors."""
        return self.rotation.dtype

    @property
    def device(self) -> torch.device:
        """Device of both tensors."""
        return self.rotation.device

    @property
    def requires_grad(self) -> bool:
        """Whether either tensor requires gradients."""
        return self.rotation.requires_grad or self.translation.requires_grad

    def numel(self) -> int:
        """Number of transforms in the batch."""
        return self.shape.numel()

    def __len__(self) -> int:
        """Size of the first batch dimension (``TypeError`` for batch shape ``()``)."""
        if self.ndim == 0:
            raise TypeError("len() of a 0-d SE3 (batch shape ())")
        return self.shape[0]

    def __iter__(self) -> Iterator[SE3]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, index: Any) -> SE3:
        """Index the batch dimensions like a tensor (ints, slices, ``...``, ``None``, index and bool tensors).

        The matrix dimensions are never indexed: ``g[..., 0]`` selects along the last *batch* dimension.
        """
        idx = index if isinstance(index, tuple) else (index,)
        consumed = 0
        for item in idx:
            if item is None or item is Ellipsis:
                continue
            if isinstance(item, Tensor) and item.dtype == torch.bool:
                consumed += item.ndim
            else:
                consumed += 1
        if consumed > self.ndim:
            raise IndexError(f"too many indices for SE3 with batch shape {tuple(self.shape)}")
        if not any(item is Ellipsis for item in idx):
            idx = idx + (Ellipsis,)
        return SE3.unchecked(self.rotation[idx + (slice(None), slice(None))], self.translation[idx + (slice(None),)])

    def _batch_dim(self, dim: int) -> int:
        n = self.ndim
        if not -n <= dim < n:
            raise IndexError(f"dim {dim} out of range for SE3 with {self.ndim} batch dimension(s)")
        return dim + n if dim < 0 else dim

    def reshape(self, *shape: Any) -> SE3:
        """Reshape the batch dimensions (``-1`` allowed)."""
        s = _as_shape(shape)
        return SE3.unchecked(self.rotation.reshape(s + (3, 3)), self.translation.reshape(s + (3,)))

    def view(self, *shape: Any) -> SE3:
        """Alias of :meth:`reshape` (may copy)."""
        return self.reshape(*shape)

    def flatten(self, start_dim: int = 0, end_dim: int = -1) -> SE3:
        """Flatten batch dimensions ``start_dim..end_dim``."""
        if self.ndim == 0:
            return self.reshape(1)
        a, b = self._batch_dim(start_dim), self._batch_dim(end_dim)
        s = tuple(self.shape)
        return self.reshape(s[:a] + (-1,) + s[b + 1 :])

    def unsqueeze(self, dim: int) -> SE3:
        """Insert a batch dimension of size 1 at ``dim`` (in ``[-ndim - 1, ndim]``)."""
        n = self.ndim + 1
        if not -n <= dim < n:
            raise IndexError(f"dim {dim} out of range for unsqueeze of SE3 with {self.ndim} batch dimension(s)")
        d = dim + n if dim < 0 else dim
        return SE3.unchecked(self.rotation.unsqueeze(d), self.translation.unsqueeze(d))

    def squeeze(self, dim: int | None = None) -> SE3:
        """Remove batch dimensions of size 1 (all of them, or only ``dim``)."""
        if dim is None:
            s = tuple(x for x in self.shape if x != 1)
            return self.reshape(s)
        d = self._batch_dim(dim)
        return SE3.unchecked(self.rotation.squeeze(d), self.translation.squeeze(d))

    def expand(self, *shape: Any) -> SE3:
        """Broadcast to a batch shape (``-1`` keeps a size), without copying."""
        s = _as_shape(shape)
        return SE3.unchecked(self.rotation.expand(s + (3, 3)), self.translation.expand(s + (3,)))

    def broadcast_to(self, shape: ShapeLike) -> SE3:
        """Broadcast to a batch shape, without copying."""
        return self.expand(shape)

    def movedim(self, source: int, destination: int) -> SE3:
        """Move a batch dimension."""
        s, d = self._batch_dim(source), self._batch_dim(destination)
        return SE3.unchecked(self.rotation.movedim(s, d), self.translation.movedim(s, d))

    @staticmethod
    def _check_seq(poses: Sequence[SE3], fn: str) -> None:
        if isinstance(poses, SE3) or not isinstance(poses, Sequence) or len(poses) == 0:
            raise ValueError(f"SE3.{fn} expects a non-empty list of SE3, got {type(poses).__name__}")
        for i, p in enumerate(poses):
            if not isinstance(p, SE3):
                raise TypeError(f"SE3.{fn}: expected an SE3 as element {i}, got {type(p).__name__}")

    @staticmethod
    def stack(poses: Sequence[SE3], dim: int = 0) -> SE3:
        """Stack transforms of equal batch shape along a new batch dimension ``dim``."""
        SE3._check_seq(poses, "stack")
        n = poses[0].ndim + 1
        if not -n <= dim < n:
            raise IndexError(f"dim {dim} out of range for SE3.stack of {n - 1}-d batches")
        d = dim + n if dim < 0 else dim
        return SE3.unchecked(
            torch.stack([p.rotation for p in poses], dim=d), torch.stack([p.translation for p in poses], dim=d)
        )

    @staticmethod
    def cat(poses: Sequence[SE3], dim: int = 0) -> SE3:
        """Concatenate transforms along an existing batch dimension ``dim``."""
        SE3._check_seq(poses, "cat")
        d = poses[0]._batch_dim(dim)
        if poses[0].ndim == 0:
            raise ValueError("SE3.cat needs at least one batch dimension; use SE3.stack")
        return SE3.unchecked(
            torch.cat([p.rotation for p in poses], dim=d), torch.cat([p.translation for p in poses], dim=d)
        )

    # ------------------------------------------------------------------------------------------
    # dtype / device / autograd
    # ------------------------------------------------------------------------------------------

    def to(self, *args: Any, **kwargs: Any) -> SE3:
        """Like :meth:`torch.Tensor.to` (``device=``, ``dtype=``); the dtype must stay floating."""
        R = self.rotation.to(*args, **kwargs)
        t = self.translation.to(*args, **kwargs)
        if not R.is_floating_point():
            raise TypeError(f"SE3.to: expected a floating-point dtype, got {R.dtype}")
        return SE3.unchecked(R, t)

    def double(self) -> SE3:
        """Cast to float64."""
        return self.to(dtype=torch.float64)

    def float(self) -> SE3:
        """Cast to float32."""
        return self.to(dtype=torch.float32)

    def cpu(self) -> SE3:
        """Move to the CPU."""
        return self.to(device="cpu")

    def detach(self) -> SE3:
        """Detach both tensors from the autograd graph."""
        return SE3.unchecked(self.rotation.detach(), self.translation.detach())

    def clone(self) -> SE3:
        """Copy both tensors (materializes broadcast views)."""
        return SE3.unchecked(self.rotation.clone(), self.translation.clone())

    def contiguous(self) -> SE3:
        """Contiguous copies of both tensors where needed."""
        return SE3.unchecked(self.rotation.contiguous(), self.translation.contiguous())

    def requires_grad_(self, requires_grad: bool = True) -> SE3:
        """Set ``requires_grad`` on both tensors in place; returns ``self``."""
        self.rotation.requires_grad_(requires_grad)
        self.translation.requires_grad_(requires_grad)
        return self

    def allclose(self, other: SE3, rtol: float = 1e-5, atol: float = 1e-8) -> bool:
        """Whether rotations and translations are close elementwise (shapes broadcast)."""
        return bool(torch.allclose(self.rotation, other.rotation, rtol=rtol, atol=atol)) and bool(
            torch.allclose(self.translation, other.translation, rtol=rtol, atol=atol)
        )

    def __repr__(self) -> str:
        extra = f", device={self.device}" if self.device.type != "cpu" else ""
        if self.numel() == 1 and self.ndim <= 1:
            return (
                f"SE3(rotation={self.rotation.detach().reshape(3, 3).tolist()}, "
                f"translation={self.translation.detach().reshape(3).tolist()}, dtype={self.dtype}{extra})"
            )
        return f"SE3(shape={tuple(self.shape)}, dtype={self.dtype}{extra})"
