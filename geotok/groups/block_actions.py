r"""The action :math:`\rho(g)` on one block of feature channels, written once per kind.

A feature block is ``n`` channels of ``d`` components each, held as rows: a tensor
``(..., n, d)``. This module is the single definition of how the group acts on each kind of
block; the representations of :mod:`geotok.groups.reps` (and through them
:class:`~geotok.features.FeatureType`) and the fused attention of :mod:`geotok.nn.functional` both
call it, so the two cannot drift apart.

====================  ===================================  =====================================
kind                  :math:`\rho(g)\,x` (one channel)     :math:`\rho(g)^{-1}\,x`
====================  ===================================  =====================================
``"scalars"``         :math:`x`                            :math:`x`
``"vectors"``         :math:`R\,x`                         :math:`R^\top x`
``"points"``          :math:`R\,x + t`                     :math:`R^\top (x - t)` (subtract first)
``"irreps"`` (deg l)  :math:`D^l(R)\,x`                    :math:`D^l(R)^\top x`
====================  ===================================  =====================================

In row form ``R x`` is ``x @ R^T``: one batched :func:`torch.matmul` over all channels of all
tokens, no dense block-diagonal matrix. The batch shapes of ``x[..., :-2]`` and of the group
element broadcast. Everything is computed in the dtype of the inputs (cast ``R``, ``t`` and ``D``
first). The inverse on points subtracts the translation before rotating, which is exact when
``x`` is the image of a small local point (see the precision notes of :mod:`geotok.groups.reps`);
where the inverse element :math:`g^{-1} = (R^\top, -R^\top t)` is at hand, ``act_rows(kind, x,
R^T, -R^T t, ...)`` is :math:`\rho(g^{-1})\,x = \rho(g)^{-1}\,x` as well.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

__all__ = ["BlockKind", "BLOCK_KINDS", "rotate_rows", "rigid_motion_rows", "act_rows"]

#: The kinds of feature blocks, in layout order.
BlockKind = Literal["scalars", "vectors", "points", "irreps"]
BLOCK_KINDS: tuple[str, ...] = ("scalars", "vectors", "points", "irreps")


def rotate_rows(x: Tensor, matrix: Tensor, *, inverse: bool = False) -> Tensor:
    """Multiply every row of ``x (..., n, d)`` by ``matrix (..., d, d)`` (by its transpose if ``inverse``).

    Returns ``(..., n, d)``: row ``c`` is ``(M x_c)^T`` (``(M^T x_c)^T`` with ``inverse``).
    """
    return x @ (matrix if inverse else matrix.transpose(-1, -2))


def rigid_motion_rows(x: Tensor, rotation: Tensor, translation: Tensor, *, inverse: bool = False) -> Tensor:
    """The rigid motion of every point row of ``x (..., n, 3)``: ``R p + t`` (``R^T (p - t)`` if ``inverse``).

    Args:
        x: ``(..., n, 3)`` points as rows.
        rotation: ``(..., 3, 3)``.
        translation: ``(..., 3)``.
        inverse: act with :math:`\\rho(g)^{-1}`, subtracting the translation first.

    Returns:
        ``(..., n, 3)``.
    """
    if inverse:
        return (x - translation.unsqueeze(-2)) @ rotation
    if x.dim() == 3 and rotation.dim() == 3 and translation.dim() == 2 and x.shape[0] == rotation.shape[0]:
        # one batch axis of equal size (tokens flattened, as in the fused attention): one fused
        # multiply-add kernel; equal to the expression below up to round-off
        return torch.baddbmm(translation.unsqueeze(-2), x, rotation.transpose(-1, -2))
    return x @ rotation.transpose(-1, -2) + translation.unsqueeze(-2)


def act_rows(
    kind: str,
    x: Tensor,
    rotation: Tensor | None = None,
    translation: Tensor | None = None,
    wigner: Tensor | None = None,
    *,
    inverse: bool = False,
) -> Tensor:
    r""":math:`\rho(g)\,x` (or :math:`\rho(g)^{-1}\,x`) on one block of ``kind``, shapes as above.

    Args:
        kind: one of :data:`BLOCK_KINDS`.
        x: ``(..., n, d)`` channels as rows (``d`` = 1, 3, 3 or ``2l+1``).
        rotation: ``(..., 3, 3)``, needed for vectors and points.
        translation: ``(..., 3)``, needed for points.
        wigner: ``(..., 2l+1, 2l+1)`` Wigner-D matrix of the rotation, needed for irreps.
        inverse: act with the inverse.

    Raises:
        ValueError: ``kind`` is not a block kind, or the operand it needs is ``None``.
    """
    if kind == "scalars":
        return x
    if kind == "vectors":
        return rotate_rows(x, _need(rotation, "rotation", kind), inverse=inverse)
    if kind == "points":
        return rigid_motion_rows(
            x, _need(rotation, "rotation", kind), _need(translation, "translation", kind), inverse=inverse
        )
    if kind == "irreps":
        return rotate_rows(x, _need(wigner, "wigner", kind), inverse=inverse)
    raise ValueError(f"kind: expected one of {BLOCK_KINDS}, got {kind!r}")


def _need(value: Tensor | None, name: str, kind: str) -> Tensor:
    if value is None:
        raise ValueError(f"{name}: expected a tensor to act on {kind}, got None")
    return value
