r"""Group representations acting on feature blocks.

A representation :math:`\rho` maps a group element :math:`g` to a linear (or, for points,
affine) map on a feature block of fixed width :attr:`Representation.dim`. Every representation
here offers the same three operations, batched over leading dimensions:

``rep.apply(g, x)``          :math:`\rho(g)\,x` for ``x`` of shape ``(..., dim)``
``rep.apply_inverse(g, x)``  :math:`\rho(g)^{-1}\,x = \rho(g^{-1})\,x`
``rep.affine(g)``            the dense ``(A, b)`` with ``apply(g, x) == A @ x + b`` (for tests and
                             for code that wants to fold :math:`\rho` into a matrix)

``apply`` never builds dense block-diagonal matrices: vector and point blocks are reshaped to
``(..., n, 3)`` and multiplied by ``R`` in one batched ``matmul``; a Wigner-D matrix is computed once
per group element and applied to all ``n`` copies; SO(2) blocks are rotated elementwise with
``cos``/``sin``. The action on each kind of SE(3) block is written once, in
:mod:`geotok.groups.block_actions`, which the fused attention of :mod:`geotok.nn.functional` calls
too.

Group elements are :class:`~geotok.groups.se3.SE3` transforms for :class:`ScalarRep`,
:class:`VectorRep`, :class:`PointRep`, :class:`WignerDRep` and :class:`DirectSumRep`, and angle
tensors for :class:`SO2Rep`. :class:`ScalarRep` is trivial and accepts either.

Broadcasting
------------
The batch shape of ``g`` (``g.shape`` for an SE3, the tensor shape for angles) broadcasts with
``x.shape[:-1]`` by the usual rules; the output has the broadcast batch shape. To act with one
element per token on per-head features ``(..., N, heads, head_dim)``, pass ``g.unsqueeze(-1)``.

Dtypes and precision
--------------------
Results have the dtype and device of ``x``; the group element is cast to them. Everything works in
float32 and float64 (and is differentiable in both). The point action ``R x + t`` is computed in the
input dtype, so with a float32 input and a large translation the result carries an absolute error
of about ``eps * (|x| + |t|)`` (``eps = 1.2e-7``: about 0.1 mm for ``|t|`` = 1 km); the inverse is
computed as ``R^T (x - t)`` (subtract first), which is exact when ``x`` is the image of a small
local point. Keep scenes centred, or work in float64, when translations are large compared with
the detail you need.

Wigner-D basis
--------------
:class:`WignerDRep` uses e3nn's real basis of the degree-``l`` irreducible representation
(``e3nn.o3.Irrep(l, (-1)**l).D_from_matrix``). Since e3nn 0.2.2 the degree-1 basis is the Cartesian
``(x, y, z)``, so ``D^1(R) = R`` exactly: a degree-1 irrep block transforms like a vector. (The
"standard" real spherical harmonics order ``m = -1, 0, 1`` is ``(y, z, x)``; there
``D^1(R) = P R P^T`` with the permutation ``P`` mapping ``(x, y, z)`` to ``(y, z, x)``; escnn uses that
order.) For ``l >= 2`` the matrices are built as polynomials in ``R`` by the recursion
``D^l = B_l^T (D^{l-1} \otimes D^1) B_l``, with ``B_l`` the e3nn Clebsch-Gordan (Wigner 3j)
coefficients of ``(l-1) x 1 -> l`` scaled to an isometry. This is the same matrix that e3nn returns,
but exact to float64 round-off (e3nn's Euler-angle path is accurate to about 1e-7 because its
generators are float32), free of Euler-angle singularities and with finite gradients everywhere.
Each step of the recursion is two GEMMs over all rotations at once and one batched
``(2l-1) x (2l-1)`` matmul; the Kronecker product is never formed.
"""

from __future__ import annotations

import abc
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence, Union

import torch
from torch import Tensor

from geotok.groups.block_actions import act_rows
from geotok.groups.validation import check_features, check_int, check_se3, check_shape, check_tensor

if TYPE_CHECKING:  # pragma: no cover
    from geotok.groups.se3 import SE3

__all__ = [
    "prepare_wigner",
    "Representation",
    "ScalarRep",
    "VectorRep",
    "PointRep",
    "WignerDRep",
    "SO2Rep",
    "DirectSumRep",
    "wigner_d",
]

#: The group names used by :attr:`Representation.group`.
SE3_GROUP = "SE(3)"
SO2_GROUP = "SO(2)"

GroupElement = Union["SE3", Tensor]


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _se3_class() -> type:
    from geotok.groups.se3 import SE3

    return SE3


_require_se3 = check_se3


def _check_features(x: Any, dim: int, name: str = "x") -> Tensor:
    return check_features(x, name, dim)


def _group_batch_shape(g: Any, name: str = "g") -> tuple[int, ...]:
    if isinstance(g, Tensor):
        return tuple(g.shape)
    cls = _se3_class()
    if isinstance(g, cls):
        return tuple(g.shape)
    raise TypeError(f"{name}: expected a geotok.groups.SE3 or an angle tensor, got {type(g).__name__}")


def _broadcast_shapes(a: tuple[int, ...], b: tuple[int, ...]) -> tuple[int, ...] | None:
    """Broadcast two shapes (plain Python: much cheaper than ``torch.broadcast_shapes``); ``None`` if they don't."""
    if a == b:
        return a
    n = max(len(a), len(b))
    a = (1,) * (n - len(a)) + a
    b = (1,) * (n - len(b)) + b
    out = []
    for i, j in zip(a, b):
        if i == j or j == 1:
            out.append(i)
        elif i == 1:
            out.append(j)
        else:
            return None
    return tuple(out)


def _broadcast_batch(g_shape: Sequence[int], x: Tensor, name: str = "x") -> tuple[int, ...]:
    out = _broadcast_shapes(tuple(g_shape), tuple(x.shape[:-1]))
    if out is None:
        raise ValueError(
            f"{name}: expected a batch shape that broadcasts with g's {tuple(g_shape)}, got "
            f"{tuple(x.shape[:-1])} (shape {tuple(x.shape)}; it does not broadcast); unsqueeze g to act on extra axes"
        )
    return out


def _rotation_like(g: "SE3", x: Tensor) -> Tensor:
    return g.rotation.to(dtype=x.dtype, device=x.device)


def _translation_like(g: "SE3", x: Tensor) -> Tensor:
    return g.translation.to(dtype=x.dtype, device=x.device)


def _act_on_channels(
    kind: str,
    x: Tensor,
    n: int,
    d: int,
    rotation: Tensor | None = None,
    translation: Tensor | None = None,
    wigner: Tensor | None = None,
    inverse: bool = False,
) -> Tensor:
    """:func:`~geotok.groups.block_actions.act_rows` on the ``n`` contiguous ``d``-channels of ``x (..., n*d)``."""
    out = act_rows(kind, x.reshape(*x.shape[:-1], n, d), rotation, translation, wigner, inverse=inverse)
    return out.reshape(*out.shape[:-2], n * d)


def _batched_block_diag(blocks: Tensor) -> Tensor:
    """``blocks (..., k, a, a)`` -> block-diagonal ``(..., k*a, k*a)``."""
    k, a = blocks.shape[-3], blocks.shape[-1]
    eye = torch.eye(k, dtype=blocks.dtype, device=blocks.device)
    out = torch.einsum("kj,...kab->...kajb", eye, blocks)
    return out.reshape(*blocks.shape[:-3], k * a, k * a)


def _expand_to(x: Tensor, batch: tuple[int, ...]) -> Tensor:
    if tuple(x.shape[:-1]) == batch:
        return x
    return x.expand(*batch, x.shape[-1])


# ----------------------------------------------------------------------------------------------
# Wigner-D matrices in e3nn's real basis
# ----------------------------------------------------------------------------------------------


#: ``{l: (B, B_rbd)}`` in float64, filled by :func:`prepare_wigner` (a plain dict, not an lru_cache, so
#: that code compiled with :func:`torch.compile` reads the entries as constants instead of tracing e3nn)
_CG_F64: dict[int, tuple[Tensor, Tensor]] = {}


def prepare_wigner(max_l: int) -> None:
    """Compute the constants of :func:`wigner_d` up to degree ``max_l`` once per process.

    :class:`~geotok.features.FeatureType` calls it for its irreps, so layers built from feature
    types compile with :func:`torch.compile` without graph breaks (the constants come from e3nn's
    Clebsch-Gordan coefficients, which dynamo cannot trace). Calling it again is free.
    """
    check_int(max_l, "max_l")
    for l in range(2, max_l + 1):
        if l not in _CG_F64:
            from e3nn import o3  # imported lazily: e3nn is slow to import

            C = o3.wigner_3j(l - 1, 1, l, dtype=torch.float64)
            a, n = 2 * l - 1, 2 * l + 1
            B = (math.sqrt(2 * l + 1) * C).reshape(3 * a, n).contiguous()
            _CG_F64[l] = (B, B.reshape(a, 3, n).permute(1, 0, 2).reshape(3, a * n).contiguous())


def _cg_isometry_f64(l: int) -> Tensor:
    """``sqrt(2l+1) * wigner_3j(l-1, 1, l)`` in float64, reshaped to ``(3 (2l-1), 2l+1)``: an isometry."""
    prepare_wigner(l)
    return _CG_F64[l][0]


@functools.lru_cache(maxsize=64)
def _cg_isometry_eager(l: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    return _cg_isometry_f64(l).to(dtype=dtype, device=device)


@functools.lru_cache(maxsize=64)
def _cg_isometry_rbd_eager(l: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    prepare_wigner(l)
    return _CG_F64[l][1].to(dtype=dtype, device=device)


def _cg_isometry(l: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """:func:`_cg_isometry_f64` in ``dtype`` on ``device`` (cached; read from :data:`_CG_F64` when compiling)."""
    if torch.compiler.is_compiling() and l in _CG_F64:
        return _CG_F64[l][0].to(dtype=dtype, device=device)
    return _cg_isometry_eager(l, dtype, device)


def _cg_isometry_rbd(l: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """:func:`_cg_isometry` rearranged from ``[(c, d), j]`` to ``[d, (c, j)]``, shape ``(3, (2l-1)(2l+1))``."""
    if torch.compiler.is_compiling() and l in _CG_F64:
        return _CG_F64[l][1].to(dtype=dtype, device=device)
    return _cg_isometry_rbd_eager(l, dtype, device)


#: below this many multiply-adds the batched (a x a) product of :func:`wigner_d` is done by broadcasting
_SMALL_BMM = 1 << 16


def wigner_d(l: int, rotation: Tensor) -> Tensor:
    r"""Real Wigner-D matrix of degree ``l`` in e3nn's basis.

    Equal to ``e3nn.o3.Irrep(l, (-1)**l).D_from_matrix(rotation)`` (to float64 round-off, where e3nn
    itself is accurate to about 1e-7); ``wigner_d(1, R) == R`` and ``wigner_d(0, R) == [[1]]``.
    Computed as a polynomial in ``R`` (see the module notes), so it is exact, batched and has
    finite gradients everywhere.

    Args:
        l: degree, ``l >= 0``.
        rotation: rotation matrices, shape ``(..., 3, 3)``, floating point.

    Returns:
        Tensor of shape ``(..., 2l+1, 2l+1)``, same dtype and device as ``rotation``.
    """
    l = check_int(l, "l")
    check_tensor(rotation, "rotation", floating=False)
    check_shape(rotation, "rotation", (3, 3))
    check_tensor(rotation, "rotation")
    if l == 0:
        return torch.ones(*rotation.shape[:-2], 1, 1, dtype=rotation.dtype, device=rotation.device)
    batch = rotation.shape[:-2]
    R = rotation.reshape(-1, 3, 3)
    m = R.shape[0]
    D = R
    for k in range(2, l + 1):
        a, n = 2 * k - 1, 2 * k + 1
        B = _cg_isometry_rbd(k, rotation.dtype, rotation.device)  # (3, a n): B[(c, d), j] as [d, (c, j)]
        # D^k = B^T (D^{k-1} (x) R) B without forming the (..., 3a, 3a) Kronecker product (fewer flops,
        # no per-token temporaries of that size, a much cheaper backward pass):
        # T[t, b, c, j] = sum_d R[t, b, d] B[(c, d), j]            one GEMM over all tokens
        T = (R.reshape(m * 3, 3) @ B).reshape(m, 3, a, n)
        # Y[t, a', b, j] = sum_c D[t, a', c] T[t, b, c, j]          one batched (a x a) matmul
        T = T.transpose(1, 2).reshape(m, a, 3 * n)
        if m * a * a * 3 * n <= _SMALL_BMM:
            # tiny batches: a broadcast product avoids bmm's thread pool, whose wake-up latency
            # (milliseconds on a busy CPU) dwarfs the few thousand flops
            Y = (D.unsqueeze(-1) * T.unsqueeze(-3)).sum(-2)
        else:
            Y = torch.bmm(D, T)  # (m, a', (b, j))
        # D^k[t, i, j] = sum_{a', b} B[(a', b), i] Y[t, a', b, j]   one GEMM over all tokens
        Y = Y.reshape(m, 3 * a, n).transpose(1, 2).reshape(m * n, 3 * a)
        D = (Y @ _cg_isometry(k, rotation.dtype, rotation.device)).reshape(m, n, n).transpose(1, 2)
    return D.reshape(*batch, 2 * l + 1, 2 * l + 1)


# ----------------------------------------------------------------------------------------------
# representations
# ----------------------------------------------------------------------------------------------


class Representation(abc.ABC):
    """Base class of the representations: a width, a group and the action.

    Subclasses are immutable value objects (frozen dataclasses) that compare and hash by their
    parameters. ``rep1 + rep2`` is the direct sum. Subclasses implement ``_check_group`` and
    ``_act``; :meth:`apply` and :meth:`apply_inverse` validate the arguments once and then act.

    Attributes:
        group: ``"SE(3)"`` (elements are :class:`~geotok.groups.se3.SE3`), ``"SO(2)"`` (elements are
            angle tensors) or ``None`` for a representation that accepts any group (the trivial one).
    """

    group: str | None = SE3_GROUP

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Width of the feature block the representation acts on."""

    def apply(self, g: GroupElement, x: Tensor) -> Tensor:
        r"""Return :math:`\rho(g)\,x`.

        Args:
            g: group element with batch shape ``G`` (an SE3 or, for SO(2), an angle tensor).
            x: features, shape ``(..., dim)``; ``x.shape[:-1]`` broadcasts with ``G``.

        Returns:
            Tensor of shape ``broadcast(G, x.shape[:-1]) + (dim,)``, dtype and device of ``x``.

        Raises:
            TypeError: ``g`` is not an element of :attr:`group`, or ``x`` is not a floating tensor.
            ValueError: ``x.shape[-1] != dim`` or the batch shapes do not broadcast.
        """
        g = self._check_group(g)
        _check_features(x, self.dim)
        batch = _broadcast_batch(_group_batch_shape(g), x)
        return _expand_to(self._act(g, x, False), batch)

    def apply_inverse(self, g: GroupElement, x: Tensor) -> Tensor:
        r"""Return :math:`\rho(g)^{-1}\,x = \rho(g^{-1})\,x`; arguments, shapes and errors as in :meth:`apply`."""
        g = self._check_group(g)
        _check_features(x, self.dim)
        batch = _broadcast_batch(_group_batch_shape(g), x)
        return _expand_to(self._act(g, x, True), batch)

    @abc.abstractmethod
    def affine(self, g: GroupElement) -> tuple[Tensor, Tensor]:
        """Dense matrix form: ``(A, b)`` with ``apply(g, x) == A @ x + b``.

        Args:
            g: group element with batch shape ``G``.

        Returns:
            ``A`` of shape ``G + (dim, dim)`` and ``b`` of shape ``G + (dim,)``, dtype of ``g``.
            ``b`` is zero unless the representation contains points.
        """

    @property
    def is_linear(self) -> bool:
        """``False`` when the action has a translation part (points), ``True`` otherwise."""
        return True

    def _check_group(self, g: Any) -> Any:
        """Validate (and possibly convert) a group element; raise ``TypeError`` otherwise."""
        return _require_se3(g)

    @abc.abstractmethod
    def _act(self, g: Any, x: Tensor, inverse: bool) -> Tensor:
        """The action on validated arguments (may return a smaller, broadcastable batch shape)."""

    def __add__(self, other: "Representation") -> "DirectSumRep":
        if not isinstance(other, Representation):
            return NotImplemented
        return DirectSumRep([self, other])


def _affine_dtype(g: GroupElement) -> tuple[torch.dtype, torch.device]:
    if isinstance(g, Tensor):
        dtype = g.dtype if g.is_floating_point() else torch.get_default_dtype()
        return dtype, g.device
    return g.dtype, g.device


def _check_multiplicity(n: Any, name: str = "n") -> int:
    return check_int(n, name)


def _repeat_blocks(M: Tensor, n: int) -> Tensor:
    """``n`` copies of ``M (..., d, d)`` on the diagonal of ``(..., n d, n d)``."""
    d = M.shape[-1]
    return _batched_block_diag(M.unsqueeze(-3).expand(*M.shape[:-2], n, d, d))


@dataclass(frozen=True)
class ScalarRep(Representation):
    """Trivial representation on ``n`` scalars: :math:`\\rho(g) = I`.

    Accepts any group element (SE3 or angle tensor); the output is ``x`` broadcast to the joint
    batch shape (a view when broadcasting is needed, ``x`` itself otherwise).
    """

    n: int = 1
    group = None

    def __post_init__(self) -> None:
        _check_multiplicity(self.n)

    @property
    def dim(self) -> int:
        return self.n

    def _check_group(self, g: Any) -> Any:
        _group_batch_shape(g)
        return g

    def _act(self, g: Any, x: Tensor, inverse: bool) -> Tensor:
        return x

    def affine(self, g: GroupElement) -> tuple[Tensor, Tensor]:
        shape = _group_batch_shape(g)
        dtype, device = _affine_dtype(g)
        A = torch.eye(self.n, dtype=dtype, device=device).expand(*shape, self.n, self.n)
        return A, torch.zeros(*shape, self.n, dtype=dtype, device=device)


@dataclass(frozen=True)
class VectorRep(Representation):
    """Rotation of ``n`` vectors: each contiguous ``(x, y, z)`` triple maps to ``R v``.

    Translations do not act on vectors.
    """

    n: int = 1

    def __post_init__(self) -> None:
        _check_multiplicity(self.n)

    @property
    def dim(self) -> int:
        return 3 * self.n

    def _act(self, g: "SE3", x: Tensor, inverse: bool) -> Tensor:
        return _act_on_channels("vectors", x, self.n, 3, _rotation_like(g, x), inverse=inverse)

    def affine(self, g: "SE3") -> tuple[Tensor, Tensor]:
        _require_se3(g)
        R = g.rotation
        return _repeat_blocks(R, self.n), torch.zeros(*R.shape[:-2], self.dim, dtype=R.dtype, device=R.device)


@dataclass(frozen=True)
class PointRep(Representation):
    """Rigid motion of ``n`` points: each contiguous ``(x, y, z)`` triple maps to ``R p + t``.

    The inverse is computed as ``R^T (p - t)``; see the module notes on float32 precision with
    large translations.
    """

    n: int = 1

    def __post_init__(self) -> None:
        _check_multiplicity(self.n)

    @property
    def dim(self) -> int:
        return 3 * self.n

    @property
    def is_linear(self) -> bool:
        return self.n == 0

    def _act(self, g: "SE3", x: Tensor, inverse: bool) -> Tensor:
        R, t = _rotation_like(g, x), _translation_like(g, x)
        return _act_on_channels("points", x, self.n, 3, R, t, inverse=inverse)

    def affine(self, g: "SE3") -> tuple[Tensor, Tensor]:
        _require_se3(g)
        R, t = g.rotation, g.translation
        b = t.unsqueeze(-2).expand(*t.shape[:-1], self.n, 3).reshape(*t.shape[:-1], self.dim)
        return _repeat_blocks(R, self.n), b


@dataclass(frozen=True)
class WignerDRep(Representation):
    """``n`` copies of the real Wigner-D representation of degree ``l`` (e3nn's basis).

    Features are laid out as ``n`` contiguous blocks of ``2l+1``. The ``(2l+1) x (2l+1)`` matrix is
    computed once per group element (:func:`wigner_d`) and applied to all copies in one matmul.
    Translations do not act. For ``l = 1`` e3nn's basis is ``(x, y, z)`` and the action equals
    :class:`VectorRep`'s; ``l = 0`` is trivial.
    """

    l: int
    n: int = 1

    def __post_init__(self) -> None:
        check_int(self.l, "l")
        _check_multiplicity(self.n)

    @property
    def dim(self) -> int:
        return (2 * self.l + 1) * self.n

    def matrix(self, g: "SE3") -> Tensor:
        """The ``(..., 2l+1, 2l+1)`` Wigner-D matrix of ``g``'s rotation."""
        _require_se3(g)
        return wigner_d(self.l, g.rotation)

    def _act(self, g: "SE3", x: Tensor, inverse: bool) -> Tensor:
        if self.n == 0:
            return x
        D = wigner_d(self.l, _rotation_like(g, x))
        return _act_on_channels("irreps", x, self.n, 2 * self.l + 1, wigner=D, inverse=inverse)

    def affine(self, g: "SE3") -> tuple[Tensor, Tensor]:
        D = self.matrix(g)
        return _repeat_blocks(D, self.n), torch.zeros(*D.shape[:-2], self.dim, dtype=D.dtype, device=D.device)


def _as_angle(theta: Any) -> Tensor:
    if isinstance(theta, (int, float)) and not isinstance(theta, bool):
        return torch.tensor(float(theta), dtype=torch.float64)
    if not isinstance(theta, Tensor):
        raise TypeError(f"g: expected an angle tensor (or a number) for SO2Rep, got {type(theta).__name__}")
    return theta


@dataclass(frozen=True)
class SO2Rep(Representation):
    r"""RoPE-style SO(2) blocks: pair ``k`` (channels ``2k, 2k+1``) rotates by ``frequencies[k] * theta``.

    .. math::

        \begin{pmatrix} y_{2k} \\ y_{2k+1} \end{pmatrix} =
        \begin{pmatrix} \cos \omega_k\theta & -\sin \omega_k\theta \\
                        \sin \omega_k\theta & \cos \omega_k\theta \end{pmatrix}
        \begin{pmatrix} x_{2k} \\ x_{2k+1} \end{pmatrix}

    Group elements are angle tensors ``theta`` of shape ``(...)`` (or Python numbers), composed by
    addition: ``apply(a + b, x) == apply(a, apply(b, x))``. With integer frequencies this is a
    representation of SO(2) (``theta`` and ``theta + 2 pi`` act alike); with real frequencies, of the
    translation group of the line, as in rotary position embeddings. Applied elementwise with
    ``cos``/``sin``; no matrices are built. Angles are multiplied in the dtype of ``x``: in float32,
    keep ``|frequency * theta|`` moderate (errors grow like ``eps * |frequency * theta|``).
    """

    frequencies: tuple[float, ...]
    group = SO2_GROUP

    def __init__(self, frequencies: Sequence[float] | Tensor) -> None:
        if isinstance(frequencies, Tensor):
            if frequencies.ndim != 1:
                raise ValueError(f"frequencies: expected a one-dimensional tensor, got shape {tuple(frequencies.shape)}")
            freqs = tuple(float(f) for f in frequencies.detach().cpu().tolist())
        else:
            try:
                freqs = tuple(float(f) for f in frequencies)
            except TypeError:
                raise TypeError(
                    f"frequencies: expected a sequence of numbers, got {type(frequencies).__name__}"
                ) from None
        if not all(math.isfinite(f) for f in freqs):
            raise ValueError(f"frequencies: expected finite numbers, got {freqs}")
        object.__setattr__(self, "frequencies", freqs)

    @property
    def dim(self) -> int:
        return 2 * len(self.frequencies)

    def _check_group(self, g: Any) -> Tensor:
        return _as_angle(g)

    def _angles(self, theta: Tensor, dtype: torch.dtype, device: torch.device) -> Tensor:
        freqs = torch.tensor(self.frequencies, dtype=dtype, device=device)
        return theta.to(dtype=dtype, device=device).unsqueeze(-1) * freqs  # (..., F)

    def _act(self, g: Tensor, x: Tensor, inverse: bool) -> Tensor:
        ang = self._angles(g, x.dtype, x.device)
        c, s = torch.cos(ang), torch.sin(ang)
        if inverse:
            s = -s
        xb = x.reshape(*x.shape[:-1], len(self.frequencies), 2)
        x0, x1 = xb[..., 0], xb[..., 1]
        out = torch.stack((c * x0 - s * x1, s * x0 + c * x1), dim=-1)
        return out.reshape(*out.shape[:-2], self.dim)

    def affine(self, g: Tensor | float) -> tuple[Tensor, Tensor]:
        theta = _as_angle(g)
        dtype, device = _affine_dtype(theta)
        ang = self._angles(theta, dtype, device)
        c, s = torch.cos(ang), torch.sin(ang)
        blocks = torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)  # (..., F, 2, 2)
        A = _batched_block_diag(blocks)
        return A, torch.zeros(*ang.shape[:-1], self.dim, dtype=ang.dtype, device=ang.device)


@dataclass(frozen=True)
class DirectSumRep(Representation):
    """Direct sum: the components act on consecutive slices of the feature vector.

    Nested direct sums are flattened. All components must act on the same group (the trivial
    :class:`ScalarRep` goes with any). ``apply`` validates once, slices ``x``, applies each
    component and concatenates.
    """

    reps: tuple[Representation, ...]

    def __init__(self, reps: Sequence[Representation]) -> None:
        flat: list[Representation] = []
        try:
            items = list(reps)
        except TypeError:
            raise TypeError(f"reps: expected a sequence of Representation, got {type(reps).__name__}") from None
        for i, r in enumerate(items):
            if isinstance(r, DirectSumRep):
                flat.extend(r.reps)
            elif isinstance(r, Representation):
                flat.append(r)
            else:
                raise TypeError(f"reps[{i}]: expected a Representation, got {type(r).__name__}")
        groups = {r.group for r in flat if r.group is not None}
        if len(groups) > 1:
            raise ValueError(f"reps: expected representations of one group, got different groups {sorted(groups)}")
        object.__setattr__(self, "reps", tuple(flat))
        slices, start = [], 0
        for r in flat:
            slices.append(slice(start, start + r.dim))
            start += r.dim
        object.__setattr__(self, "_slices", tuple(slices))
        object.__setattr__(self, "_dim", start)

    @property
    def group(self) -> str | None:  # type: ignore[override]
        for r in self.reps:
            if r.group is not None:
                return r.group
        return None

    @property
    def dim(self) -> int:
        return self._dim  # type: ignore[attr-defined]

    @property
    def slices(self) -> tuple[slice, ...]:
        """The slice of the feature vector each component acts on, in order."""
        return self._slices  # type: ignore[attr-defined]

    @property
    def is_linear(self) -> bool:
        return all(r.is_linear for r in self.reps)

    def _check_group(self, g: Any) -> Any:
        group = self.group
        if group == SO2_GROUP:
            return _as_angle(g)
        if group == SE3_GROUP:
            return _require_se3(g)
        _group_batch_shape(g)
        return g

    def _act(self, g: Any, x: Tensor, inverse: bool) -> Tensor:
        batch = _broadcast_batch(_group_batch_shape(g), x)
        parts = [
            _expand_to(r._act(g, x[..., sl], inverse), batch)
            for r, sl in zip(self.reps, self.slices)
            if r.dim > 0
        ]
        if not parts:
            return x
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def affine(self, g: GroupElement) -> tuple[Tensor, Tensor]:
        g = self._check_group(g)
        shape = _group_batch_shape(g)
        dtype, device = _affine_dtype(g)
        dim = self.dim
        rows, bs = [], []
        for r, sl in zip(self.reps, self.slices):
            if r.dim == 0:
                continue
            A, b = r.affine(g)
            A = A.to(dtype=dtype).expand(*shape, r.dim, r.dim)
            left = torch.zeros(*shape, r.dim, sl.start, dtype=dtype, device=device)
            right = torch.zeros(*shape, r.dim, dim - sl.stop, dtype=dtype, device=device)
            rows.append(torch.cat((left, A, right), dim=-1))
            bs.append(b.to(dtype=dtype).expand(*shape, r.dim))
        if not rows:
            return (torch.zeros(*shape, 0, 0, dtype=dtype, device=device),
                    torch.zeros(*shape, 0, dtype=dtype, device=device))  # fmt: skip
        return torch.cat(rows, dim=-2), torch.cat(bs, dim=-1)
