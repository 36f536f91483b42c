"""Shared argument checks for geotok: the one validation module, with one message style.

Every check raises :class:`ValueError` (or :class:`TypeError` for an argument of the wrong
type) whose message names the argument, says what was expected and what came, in the form
``name: expected ..., got ...``, e.g.::

    ValueError: rotation: expected shape (..., 3, 3), got (4, 3)

The checks are meant for public entry points (constructors, conversions from user data).
They read tensor values (``bool(...)`` on a reduction), so they synchronise with the device
and should be kept out of hot inner loops; every geotok class offers an unchecked path.

While :func:`torch.compile` traces (:func:`values_checked` is ``False``), the checks of tensor
*values* (finite, orthonormal, unit norm) are skipped, so compiled code has no graph breaks; the
checks of types and shapes still run. Validate data eagerly where it enters (the first eager
call) when compiling a whole pipeline.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:  # pragma: no cover
    from geotok.groups.se3 import SE3

__all__ = [
    "values_checked",
    "check_tensor",
    "check_shape",
    "check_finite",
    "check_rotation_matrix",
    "check_unit_quaternion",
    "check_same_dtype_device",
    "rotation_tolerance",
    "quaternion_tolerance",
    "format_shape",
    "det3",
    "check_int",
    "check_probability",
    "check_features",
    "check_se3",
]


def values_checked() -> bool:
    """Whether checks of tensor values run: ``False`` while :func:`torch.compile` traces.

    A value check calls ``bool()`` on a tensor, which breaks the graph of compiled code (and
    synchronises with the device); shape and type checks are static and always run.
    """
    return not torch.compiler.is_compiling()


def format_shape(shape: Sequence[int | None], *, leading: bool = False) -> str:
    """Format a shape for error messages: ``(..., 3, 3)`` or ``(4, 3)``.

    Args:
        shape: the sizes; ``None`` is printed as ``*`` (any size).
        leading: prefix ``...`` for "any leading batch dimensions".
    """
    parts = ["*" if s is None else str(int(s)) for s in shape]
    if leading:
        parts = ["..."] + parts
    if len(parts) == 1 and not leading:
        return f"({parts[0]},)"
    return "(" + ", ".join(parts) + ")"


def check_tensor(x: object, name: str, *, floating: bool = True) -> Tensor:
    """Check that ``x`` is a :class:`torch.Tensor` (of a floating dtype if ``floating``).

    Args:
        x: the object to check.
        name: the argument name used in the error message.
        floating: also require a floating-point dtype.

    Returns:
        ``x`` unchanged, so that the check can be used inline.

    Raises:
        TypeError: if ``x`` is not a tensor or not floating point.
    """
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if floating and not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    return x


def check_shape(x: Tensor, name: str, trailing_shape: Sequence[int | None], *, min_batch_dims: int = 0) -> Tensor:
    """Check the trailing dimensions of ``x``.

    Args:
        x: tensor of shape ``(..., *trailing_shape)``.
        name: the argument name used in the error message.
        trailing_shape: the expected trailing sizes; ``None`` matches any size.
        min_batch_dims: the minimum number of leading (batch) dimensions.

    Returns:
        ``x`` unchanged.

    Raises:
        TypeError: if ``x`` is not a tensor.
        ValueError: if the trailing dimensions do not match.
    """
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    trailing = tuple(trailing_shape)
    n = len(trailing)
    ok = x.ndim >= n + min_batch_dims and all(
        want is None or have == want for have, want in zip(x.shape[x.ndim - n :], trailing)
    )
    if not ok:
        expected = format_shape(trailing, leading=True)
        if min_batch_dims:
            expected += f" with at least {min_batch_dims} leading dimension(s)"
        raise ValueError(f"{name}: expected shape {expected}, got {tuple(x.shape)}")
    return x


def check_finite(x: Tensor, name: str) -> Tensor:
    """Check that every entry of ``x`` is finite (no NaN, no +-inf).

    Args:
        x: tensor of any shape.
        name: the argument name used in the error message.

    Returns:
        ``x`` unchanged.

    Raises:
        ValueError: if ``x`` contains NaN or infinite values.
    """
    if (x.is_floating_point() or x.is_complex()) and values_checked():
        finite = torch.isfinite(x.detach())
        if not bool(finite.all()):
            n_bad = int((~finite).sum())
            raise ValueError(
                f"{name}: expected finite values, got {n_bad} NaN or infinite value(s) in a tensor of shape "
                f"{tuple(x.shape)}"
            )
    return x


def rotation_tolerance(dtype: torch.dtype) -> float:
    """Default tolerance on ``max |R^T R - I|`` for a rotation matrix of this dtype.

    Generous on purpose (it catches wrong inputs, not rounding drift): float64 ``1e-6``
    (so float32 data cast to float64 passes), float32 ``1e-4``, half precision ``1e-2``.
    """
    if dtype == torch.float64:
        return 1e-6
    if dtype == torch.float32:
        return 1e-4
    return 1e-2


def quaternion_tolerance(dtype: torch.dtype) -> float:
    """Default tolerance on ``| |q| - 1 |`` for a unit quaternion of this dtype.

    float64 ``1e-5``, float32 ``1e-4``, half precision ``1e-2`` (conversions divide by ``|q|^2``,
    so a slightly non-unit quaternion still gives an exact rotation).
    """
    if dtype == torch.float64:
        return 1e-5
    return rotation_tolerance(dtype)


def det3(M: Tensor) -> Tensor:
    """Determinants of 3x3 matrices ``(..., 3, 3) -> (...)`` by the triple product.

    Much cheaper than :func:`torch.linalg.det` for small batches on the CPU (which goes through a
    batched LU factorization).
    """
    c0, c1, c2 = M[..., :, 0], M[..., :, 1], M[..., :, 2]
    c0, c1 = torch.broadcast_tensors(c0, c1)
    return (torch.linalg.cross(c0, c1, dim=-1) * c2).sum(-1)


def check_rotation_matrix(R: Tensor, name: str, atol: float | None = None) -> Tensor:
    """Check that ``R`` holds rotation matrices: shape ``(..., 3, 3)``, finite, orthonormal, det +1.

    Args:
        R: tensor of shape ``(..., 3, 3)``.
        name: the argument name used in the error message.
        atol: tolerance on ``max |R^T R - I|``; default :func:`rotation_tolerance` of ``R.dtype``.

    Returns:
        ``R`` unchanged.

    Raises:
        TypeError: if ``R`` is not a floating-point tensor.
        ValueError: if the shape is wrong, an entry is not finite, a matrix is not orthonormal
            or is a reflection (det -1).
    """
    check_tensor(R, name)
    check_shape(R, name, (3, 3))
    check_finite(R, name)
    if R.numel() == 0 or not values_checked():
        return R
    tol = rotation_tolerance(R.dtype) if atol is None else float(atol)
    Rd = R.detach()
    eye = torch.eye(3, dtype=Rd.dtype, device=Rd.device)
    err = (Rd.transpose(-1, -2) @ Rd - eye).abs().amax()
    if not bool(err <= tol):
        raise ValueError(
            f"{name}: expected rotation matrices (orthonormal, det +1) of shape (..., 3, 3), got "
            f"max |R^T R - I| = {float(err):.3g} above the tolerance {tol:.3g}"
        )
    det = det3(Rd.to(torch.float64) if Rd.dtype in (torch.float16, torch.bfloat16) else Rd)
    if not bool((det > 0).all()):
        raise ValueError(
            f"{name}: expected rotation matrices with det +1, got {int((det <= 0).sum())} reflection(s) (det -1)"
        )
    return R


def check_unit_quaternion(q: Tensor, name: str, atol: float | None = None) -> Tensor:
    """Check that ``q`` holds unit quaternions: shape ``(..., 4)``, finite, ``| |q| - 1 | <= atol``.

    The check does not depend on the component order (wxyz or xyzw).

    Args:
        q: tensor of shape ``(..., 4)``.
        name: the argument name used in the error message.
        atol: tolerance on the norm; default :func:`quaternion_tolerance` of ``q.dtype``.

    Returns:
        ``q`` unchanged.

    Raises:
        TypeError: if ``q`` is not a floating-point tensor.
        ValueError: if the shape is wrong, an entry is not finite or a norm is not 1.
    """
    check_tensor(q, name)
    check_shape(q, name, (4,))
    check_finite(q, name)
    if q.numel() == 0 or not values_checked():
        return q
    tol = quaternion_tolerance(q.dtype) if atol is None else float(atol)
    err = (torch.linalg.vector_norm(q.detach(), dim=-1) - 1).abs().amax()
    if not bool(err <= tol):
        raise ValueError(
            f"{name}: expected unit quaternions of shape (..., 4), got max | |q| - 1 | = {float(err):.3g} "
            f"above the tolerance {tol:.3g}"
        )
    return q


def check_same_dtype_device(a: Tensor, a_name: str, b: Tensor, b_name: str) -> None:
    """Check that two tensors share dtype and device.

    Raises:
        TypeError: if the dtypes differ.
        ValueError: if the devices differ.
    """
    if a.dtype != b.dtype:
        raise TypeError(f"{a_name}, {b_name}: expected the same dtype, got {a.dtype} and {b.dtype}")
    if a.device != b.device:
        raise ValueError(f"{a_name}, {b_name}: expected the same device, got {a.device} and {b.device}")


def check_int(value: object, name: str, *, minimum: int = 0) -> int:
    """Check that ``value`` is an integer ``>= minimum`` and return it as a plain ``int``.

    numpy and torch integers are accepted (anything with ``__index__``); ``bool`` is not.

    Raises:
        TypeError: ``value`` is not an integer.
        ValueError: ``value < minimum``.
    """
    if isinstance(value, bool) or not hasattr(type(value), "__index__"):
        raise TypeError(f"{name}: expected an int, got {type(value).__name__} {value!r}")
    value = operator.index(value)  # type: ignore[call-overload]
    if value < minimum:
        what = {0: "a non-negative int", 1: "a positive int"}.get(minimum, f"an int >= {minimum}")
        raise ValueError(f"{name}: expected {what}, got {value}")
    return value


def check_probability(p: object, name: str) -> float:
    """Check that ``p`` is a number in ``[0, 1)`` (a dropout probability) and return it as a float.

    Raises:
        ValueError: ``p`` is not a number in ``[0, 1)``.
    """
    try:
        value = float(p)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a probability in [0, 1), got {p!r}") from None
    if not 0.0 <= value < 1.0:
        raise ValueError(f"{name}: expected a probability in [0, 1), got {p}")
    return value


def check_features(x: object, name: str, dim: int, *, what: str = "") -> Tensor:
    """Check that ``x`` is a floating-point tensor of shape ``(..., dim)`` and return it.

    Args:
        x: the candidate feature tensor.
        name: the argument name used in the error message.
        dim: the expected last dimension.
        what: optional words after the expected shape (e.g. ``"for feature type '2s+1v'"``).

    Raises:
        TypeError: ``x`` is not a floating-point tensor.
        ValueError: its last dimension is not ``dim``.
    """
    check_tensor(x, name)
    assert isinstance(x, Tensor)
    if x.ndim == 0 or x.shape[-1] != dim:
        suffix = f" {what}" if what else ""
        raise ValueError(f"{name}: expected shape (..., {dim}){suffix}, got {tuple(x.shape)}")
    return x


def check_se3(g: object, name: str = "g") -> "SE3":
    """Check that ``g`` is a :class:`~geotok.groups.se3.SE3` and return it.

    Raises:
        TypeError: it is not.
    """
    from geotok.groups.se3 import SE3  # imported here: se3 imports this module

    if not isinstance(g, SE3):
        raise TypeError(f"{name}: expected a geotok.groups.SE3, got {type(g).__name__}")
    return g
