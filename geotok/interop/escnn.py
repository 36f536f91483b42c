r"""geotok <-> escnn: feature types as ``FieldType`` on ``no_base_space(SO(3))`` and tokens as ``GeometricTensor``.

escnn's field types on the gspace without base space (:func:`escnn.gspaces.no_base_space` of
``so3_group()``) describe exactly what geotok's world-frame tensors are: one feature vector per
token that transforms under a rotation. :func:`field_type_from_feature_type` lists
``irrep(0)`` for every scalar, ``irrep(1)`` for every vector and (relative) point, then
``irrep(l)`` per irreps copy, in geotok's layout order.

Basis change: escnn's real basis of ``irrep(l)`` is not e3nn's. For ``l = 1`` it is the
spherical-harmonics order ``(y, z, x)``; in general ``Q_l D_escnn^l(R) Q_l^T = D_geotok^l(R)`` for a
fixed orthogonal ``Q_l`` (unique up to sign by Schur's lemma), computed once per degree by
:func:`escnn_basis` (for ``l = 1`` a signed permutation). :func:`tokens_to_escnn` applies
``Q_l^T`` to every block, :func:`tokens_from_escnn` applies ``Q_l``.

escnn tensors on this gspace are ``(M, C)``: the batch and token axes are flattened to ``M`` and
restored on the way back.

Requires escnn (``pip install escnn``; it needs a Fortran compiler for one of its dependencies).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from geotok.features import FeatureType, as_feature_type
from geotok.groups.reps import wigner_d
from geotok.groups.se3 import SE3
from geotok.interop import require
from geotok.interop.world import WorldFrame, from_world, to_world
from geotok.tokens import GeometricTokens

__all__ = [
    "so3_gspace",
    "field_type_from_feature_type",
    "feature_type_from_field_type",
    "escnn_basis",
    "escnn_element",
    "tokens_to_escnn",
    "tokens_from_escnn",
]


def _escnn() -> Any:
    return require("escnn", "geotok.interop.escnn")


@functools.lru_cache(maxsize=8)
def so3_gspace(maxfreq: int = 2) -> Any:
    """``escnn.gspaces.no_base_space(escnn.group.so3_group(maxfreq))`` (built once per ``maxfreq``)."""
    _escnn()
    from escnn import group, gspaces

    return gspaces.no_base_space(group.so3_group(maxfreq))


def _degrees(ft: FeatureType) -> list[int]:
    """The irrep degree of every field of ``ft`` in layout order."""
    return [0] * ft.scalars + [1] * (ft.vectors + ft.points) + [l for l, m in ft.irreps for _ in range(m)]


def field_type_from_feature_type(feature_type: FeatureType | str, gspace: Any = None) -> Any:
    """The escnn ``FieldType`` of the world-frame tensor of a feature type.

    Args:
        feature_type: the geotok type.
        gspace: an escnn ``no_base_space`` gspace of SO(3); default :func:`so3_gspace` with
            ``maxfreq`` the type's largest degree (at least 2).
    """
    ft = as_feature_type(feature_type, "feature_type")
    esc = _escnn()
    degrees = _degrees(ft)
    if gspace is None:
        gspace = so3_gspace(max([2] + degrees))
    G = gspace.fibergroup
    if G.name != "SO(3)":
        raise ValueError(f"gspace: expected a gspace of SO(3) (escnn.gspaces.no_base_space(so3_group())), got {G.name}")
    return esc.nn.FieldType(gspace, [G.irrep(l) for l in degrees])


def feature_type_from_field_type(field_type: Any, *, points: int = 0) -> FeatureType:
    """The feature type of an escnn ``FieldType`` made of SO(3) irreps in geotok's layout order.

    Args:
        field_type: irreps ``irrep(0)`` first, then ``irrep(1)`` (vectors, then the last ``points``
            of them as points), then one run per degree ``l >= 2`` in increasing order.
        points: how many of the ``irrep(1)`` fields are points.

    Raises:
        ValueError: a representation is not an SO(3) irrep, or the order does not follow the layout.
    """
    degrees = []
    for rep in field_type.representations:
        if not rep.irreducible or rep.group.name != "SO(3)" or "frequency" not in rep.attributes:
            raise ValueError(f"field_type: expected irreps of SO(3) only, got {rep.name}")
        degrees.append(int(rep.attributes["frequency"]))
    if degrees != sorted(degrees):
        raise ValueError(f"field_type: expected the irreps in increasing degree (geotok's layout), got degrees {degrees}")
    counts = {l: degrees.count(l) for l in sorted(set(degrees))}
    n1 = counts.pop(1, 0)
    if isinstance(points, bool) or not isinstance(points, int) or not 0 <= points <= n1:
        raise ValueError(f"points: expected an int in [0, {n1}] (the number of irrep(1) fields), got {points!r}")
    return FeatureType(counts.pop(0, 0), n1 - points, points, tuple(counts.items()))


def escnn_element(rotation: Tensor, gspace: Any = None) -> Any:
    """The escnn group element of one rotation matrix ``(3, 3)`` (for ``field_type.transform``)."""
    if gspace is None:
        gspace = so3_gspace()
    R = rotation.detach().to(torch.float64).cpu().numpy()
    if R.shape != (3, 3):
        raise ValueError(f"rotation: expected shape (3, 3), got {tuple(rotation.shape)}")
    return gspace.fibergroup.element(R, param="MAT")


@functools.lru_cache(maxsize=None)
def _basis_f64(l: int) -> np.ndarray:
    d = 2 * l + 1
    if l == 0:
        return np.ones((1, 1))
    G = so3_gspace(max(l, 2)).fibergroup
    Rs = SE3.random((6,), generator=torch.Generator().manual_seed(1234 + l), dtype=torch.float64).rotation
    rows = []
    for R in Rs:
        Dg = wigner_d(l, R).numpy()
        De = np.asarray(G.irrep(l)(G.element(R.numpy(), param="MAT")), dtype=np.float64)
        # Q De - Dg Q = 0  <=>  (De^T kron I - I kron Dg) vec(Q) = 0   (column-major vec)
        rows.append(np.kron(De.T, np.eye(d)) - np.kron(np.eye(d), Dg))
    _, s, vt = np.linalg.svd(np.concatenate(rows, axis=0))
    if not (s[-1] < 1e-9 and s[-2] > 1e-3):  # pragma: no cover - would mean escnn changed its irreps
        raise RuntimeError(f"escnn's irrep({l}) is not equivalent to geotok's degree-{l} representation")
    Q = vt[-1].reshape(d, d, order="F")
    Q = Q * math.sqrt(d) / np.linalg.norm(Q)
    Q = Q * np.sign(Q.flat[np.argmax(np.abs(Q))])  # a fixed sign
    if l == 1:  # a signed permutation: make it exact
        Q = np.round(Q)
    return Q


def escnn_basis(l: int, dtype: torch.dtype = torch.float64, device: Any = None) -> Tensor:
    """The orthogonal ``Q_l (2l+1, 2l+1)`` with ``Q_l D_escnn^l(R) Q_l^T = wigner_d(l, R)``.

    Geotok's block ``z`` and escnn's block ``w`` of the same field are related by ``z = Q_l w``.
    """
    if isinstance(l, bool) or not isinstance(l, int) or l < 0:
        raise ValueError(f"l: expected a non-negative int, got {l!r}")
    return torch.as_tensor(_basis_f64(l), dtype=dtype, device=device)


def _change_basis(x: Tensor, ft: FeatureType, to_escnn: bool) -> Tensor:
    """Apply ``Q_l^T`` (to escnn) or ``Q_l`` (back) to every degree-``l >= 1`` block of ``x (..., C)``."""
    batch = x.shape[:-1]
    parts = [x[..., : ft.scalar_dim]]
    runs = [(1, ft.vectors + ft.points, slice(ft.scalar_dim, ft.irreps_slice.start))]
    runs += [(l, m, ft.irrep_slice(l)) for l, m in ft.irreps]
    for l, m, sl in runs:
        if m == 0:
            continue
        Q = escnn_basis(l, x.dtype, x.device)
        block = x[..., sl].reshape(*batch, m, 2 * l + 1)
        parts.append((block @ Q if to_escnn else block @ Q.T).reshape(*batch, m * (2 * l + 1)))  # rows: w = Q^T z
    return torch.cat(parts, dim=-1)


def tokens_to_escnn(
    tokens: GeometricTokens, field_type: Any = None, *, center: str | Tensor | None = "mean"
) -> tuple[Any, WorldFrame]:
    """Tokens ``(..., N)`` -> an escnn ``GeometricTensor`` ``(M, C)`` (``M`` = batch x tokens) and the
    :class:`~geotok.interop.WorldFrame` to come back.

    Args:
        tokens: the tokens.
        field_type: the escnn type (default :func:`field_type_from_feature_type` of the tokens'
            type); it must list the same degrees in the same order.
        center: see :func:`geotok.interop.to_world`.
    """
    esc = _escnn()
    ft = tokens.feature_type if isinstance(tokens, GeometricTokens) else None
    x, frame = to_world(tokens, center=center)
    assert ft is not None
    if field_type is None:
        field_type = field_type_from_feature_type(ft)
    elif _field_degrees(field_type) != _degrees(ft):
        raise ValueError(f"field_type: expected the field type of {str(ft)!r}, got {field_type}")
    w = _change_basis(x, ft, to_escnn=True)
    return esc.nn.GeometricTensor(w.reshape(-1, ft.dim), field_type), frame


def tokens_from_escnn(tensor: Any, frame: WorldFrame, feature_type: FeatureType | str) -> GeometricTokens:
    """An escnn ``GeometricTensor`` ``(M, C)`` (world frame, points relative to ``frame.center``) -> tokens
    of ``feature_type`` with ``frame``'s poses and mask.

    Raises:
        ValueError: the tensor's field type is not that of ``feature_type``, or ``M`` is not the
            frame's number of tokens.
    """
    ft = as_feature_type(feature_type, "feature_type")
    esc = _escnn()
    if not isinstance(tensor, esc.nn.GeometricTensor):
        raise TypeError(f"tensor: expected an escnn GeometricTensor, got {type(tensor).__name__}")
    if _field_degrees(tensor.type) != _degrees(ft):
        raise ValueError(f"tensor: expected the field type of {str(ft)!r}, got {tensor.type}")
    shape = tuple(frame.poses.shape)
    if tensor.tensor.ndim != 2 or tensor.tensor.shape[0] != math.prod(shape):
        raise ValueError(f"tensor: expected shape ({math.prod(shape)}, {ft.dim}) for tokens {shape}, got {tuple(tensor.tensor.shape)}")
    z = _change_basis(tensor.tensor.reshape(*shape, ft.dim), ft, to_escnn=False)
    return from_world(z, frame, ft)


def _field_degrees(field_type: Any) -> list[int | None]:
    """The SO(3) irrep degree of every field of an escnn type (``None`` for other representations)."""
    return [
        int(r.attributes["frequency"]) if r.irreducible and "frequency" in r.attributes else None
        for r in field_type.representations
    ]
