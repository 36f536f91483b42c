r"""geotok <-> e3nn: feature types as ``o3.Irreps`` and tokens as e3nn world-frame tensors.

Basis: e3nn's real basis of the degree-``l`` irrep is the one geotok uses
(:func:`geotok.groups.reps.wigner_d` equals ``Irrep(l, (-1)**l).D_from_matrix``; for ``l = 1``
it is ``(x, y, z)``, so ``D^1(R) = R``). The change of basis between a world-frame geotok tensor
and an e3nn tensor is therefore the identity, block by block, and only the types need translating:

==========================  =======================  ====================================
geotok part                 e3nn irreps              in the world frame
==========================  =======================  ====================================
``s`` scalars               ``s x 0e``               unchanged
``v`` vectors               ``v x 1o``               ``R v``
``p`` points                ``p x 1o``               ``R (p - c)``, ``c`` the centre
``m x l`` irreps            ``m x l e`` / ``l o``    ``D^l(R) z`` (parity ``(-1)**l``)
==========================  =======================  ====================================

Points are translated: they become ``1o`` vectors only relative to a centre that moves with the
scene (see :mod:`geotok.interop`). :func:`tokens_to_e3nn` and :func:`tokens_from_e3nn` do that,
and :class:`E3nnTokenLayer` wraps an e3nn module so it takes and returns tokens.

Requires e3nn (``pip install e3nn``).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from geotok.features import FeatureType, as_feature_type
from geotok.interop import require
from geotok.interop.world import WorldFrame, from_world, to_world
from geotok.nn.declared import DeclaredTypes
from geotok.tokens import GeometricTokens

__all__ = ["irreps_from_feature_type", "feature_type_from_irreps", "tokens_to_e3nn", "tokens_from_e3nn", "E3nnTokenLayer"]


def _o3() -> Any:
    return require("e3nn", "geotok.interop.e3nn").o3


def irreps_from_feature_type(feature_type: FeatureType | str) -> Any:
    """The ``e3nn.o3.Irreps`` of the world-frame tensor of a feature type (see the module table).

    The order is geotok's layout, so a world-frame tensor needs no permutation:
    ``irreps_from_feature_type("4s+2v+1p+1x2e") == Irreps("4x0e+2x1o+1x1o+1x2e")``.
    """
    ft = as_feature_type(feature_type, "feature_type")
    o3 = _o3()
    terms = [(ft.scalars, (0, 1)), (ft.vectors, (1, -1)), (ft.points, (1, -1))]
    terms += [(m, (l, (-1) ** l)) for l, m in ft.irreps]
    return o3.Irreps([(m, ir) for m, ir in terms if m > 0])


def feature_type_from_irreps(irreps: Any, *, points: int = 0, ignore_parity: bool = False) -> FeatureType:
    """The feature type whose world-frame layout is ``irreps``.

    Args:
        irreps: an ``e3nn.o3.Irreps`` (or its string) in geotok's layout order: ``0e``, then the
            ``1o`` (vectors, then points), then one block per degree ``l >= 2`` in increasing order
            (``irreps.sort().irreps.simplify()`` has that order; permute the tensor accordingly).
        points: how many of the ``1o`` are points (the last ones of the ``1o`` run); the others
            are vectors. (Degree-1 irreps of a geotok type are ``1o`` in the world frame too; they
            come back as vectors, which transform identically.)
        ignore_parity: accept parities other than ``(-1)**l`` (pseudo-scalars ``0o``,
            pseudo-vectors ``1e``, ...); geotok's types are SO(3) types and drop the parity.

    Raises:
        ValueError: the order does not follow the layout, a parity is not ``(-1)**l``, or
            ``points`` exceeds the number of ``1o``.
    """
    o3 = _o3()
    irreps = o3.Irreps(irreps)
    counts: dict[int, int] = {}
    last_l = -1
    for mul, ir in irreps:
        if mul == 0:
            continue
        if ir.p != (-1) ** ir.l and not ignore_parity:
            raise ValueError(
                f"irreps: expected parity (-1)**l for every irrep (geotok's types are SO(3) types), got {ir} in "
                f"{irreps}; pass ignore_parity=True to drop parities"
            )
        if ir.l < last_l:
            raise ValueError(
                f"irreps: expected geotok's layout order (0e, 1o, then increasing l, one block each), got {irreps}; "
                "use irreps.sort() and permute the tensor with its .inv"
            )
        if ir.l != last_l and ir.l in counts:
            raise ValueError(f"irreps: degree l = {ir.l} appears in two separate blocks of {irreps}; simplify() them")
        counts[ir.l] = counts.get(ir.l, 0) + mul
        last_l = ir.l
    n1 = counts.pop(1, 0)
    if isinstance(points, bool) or not isinstance(points, int) or not 0 <= points <= n1:
        raise ValueError(f"points: expected an int in [0, {n1}] (the number of 1o in {irreps}), got {points!r}")
    scalars = counts.pop(0, 0)
    return FeatureType(scalars, n1 - points, points, tuple(sorted(counts.items())))


def tokens_to_e3nn(tokens: GeometricTokens, *, center: str | Tensor | None = "mean") -> tuple[Tensor, WorldFrame]:
    """Tokens -> an e3nn tensor ``(..., N, dim)`` of irreps :func:`irreps_from_feature_type` and the
    :class:`~geotok.interop.WorldFrame` to come back (see :func:`geotok.interop.to_world` for ``center``)."""
    return to_world(tokens, center=center)


def tokens_from_e3nn(x: Tensor, frame: WorldFrame, feature_type: FeatureType | str) -> GeometricTokens:
    """An e3nn tensor ``(..., N, dim)`` (world frame, points relative to ``frame.center``) -> tokens of
    ``feature_type`` with ``frame``'s poses and mask (see :func:`feature_type_from_irreps`)."""
    return from_world(x, frame, feature_type)


class E3nnTokenLayer(DeclaredTypes, nn.Module):
    """An e3nn module applied to geometric tokens, token by token, in the world frame.

    ``forward(tokens)`` moves the features to the world (points relative to the mean origin of the
    valid tokens), runs ``module`` on ``(..., N, dim_in)`` and brings the result back to each
    token's frame. If ``module`` is SO(3)-equivariant from ``irreps_from_feature_type(input_type)``
    to ``irreps_from_feature_type(output_type)`` the layer is SE(3)-equivariant. With
    ``pass_positions`` the module is called as ``module(x, positions)`` with the token origins
    relative to the centre (``(..., N, 3)``, ``1o``), for modules that mix tokens by position.

    Args:
        module: the e3nn module (``o3.Linear``, ``nn.Gate``, a tensor product, ...).
        input_type: feature type of the input tokens.
        output_type: feature type of the output; its ``1o`` are split into vectors then points as
            the type says (points come back with the centre added).
        pass_positions: also pass the relative token positions.

    Raises:
        ValueError: ``module.irreps_in`` / ``module.irreps_out`` (when it has them) differ from the
            irreps of the types.
    """

    input_type_attributes = ("input_type",)  # for geotok.testing.assert_equivariant (DeclaredTypes)
    output_type_attribute = "output_type"

    def __init__(
        self, module: nn.Module, input_type: FeatureType | str, output_type: FeatureType | str, *, pass_positions: bool = False
    ) -> None:
        super().__init__()
        self.module = module
        self.input_type = as_feature_type(input_type, "input_type")
        self.output_type = as_feature_type(output_type, "output_type")
        self.pass_positions = bool(pass_positions)
        o3 = _o3()
        for attr, ft in (("irreps_in", self.input_type), ("irreps_out", self.output_type)):
            declared = getattr(module, attr, None)
            if isinstance(declared, (o3.Irreps, str)):
                want = irreps_from_feature_type(ft)
                if o3.Irreps(declared).simplify() != want.simplify():
                    raise ValueError(f"module.{attr}: expected {want} (from {ft!r}), got {o3.Irreps(declared)}")

    def forward(self, tokens: GeometricTokens) -> GeometricTokens:
        if not isinstance(tokens, GeometricTokens) or tokens.feature_type != self.input_type:
            got = str(tokens.feature_type) if isinstance(tokens, GeometricTokens) else type(tokens).__name__
            raise ValueError(f"tokens: expected GeometricTokens of type {str(self.input_type)!r}, got {got!r}")
        x, frame = to_world(tokens)
        y = self.module(x, frame.positions) if self.pass_positions else self.module(x)
        return from_world(y, frame, self.output_type)
