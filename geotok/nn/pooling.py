"""Pooling of geometric tokens into one global-frame feature."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from geotok.features import FeatureParts, FeatureType, as_feature_type
from geotok.nn.declared import DeclaredTypes
from geotok.tokens import GeometricTokens, check_tokens

__all__ = ["GlobalPool"]


class GlobalPool(DeclaredTypes, nn.Module):
    r"""Decanonicalize the tokens and average them: one world-frame feature per batch element.

    Each token's features are moved to the world frame with :meth:`GeometricTokens.to_global`
    (``rho(g_i) z_i``: vectors rotated, points rotated and translated, irreps by Wigner-D) and then
    averaged over the valid tokens:

    .. math::

       f = \frac{1}{|V|}\sum_{i \in V} \rho(g_i)\,z_i .

    The mean is an affine combination, so under a global ``g`` the scalars of ``f`` are unchanged,
    its vectors rotate with ``R_g`` and its points transform as ``R_g p + t_g``: ``f`` is an
    equivariant global-frame summary. A batch element with no valid token gives zeros.

    Args:
        feature_type: type of the token features.
        return_parts: return :class:`~geotok.features.FeatureParts` (scalars ``(..., s)``,
            vectors ``(..., v, 3)``, points ``(..., p, 3)``, irreps ``{l: (..., m, 2l+1)}``) instead of
            the flat ``FeatureType``-laid-out tensor.

    Shapes:
        tokens ``(..., N)`` with features ``(..., N, C)`` -> ``(..., C)`` (or its parts).
    """

    def __init__(self, feature_type: FeatureType | str, *, return_parts: bool = False) -> None:
        super().__init__()
        self.feature_type = as_feature_type(feature_type, "feature_type")
        self.return_parts = bool(return_parts)

    def extra_repr(self) -> str:
        return f"{str(self.feature_type)!r}, return_parts={self.return_parts}"

    def forward(self, tokens: GeometricTokens) -> Tensor | FeatureParts:
        """Pool ``tokens`` into one world-frame feature per batch element."""
        check_tokens(tokens, "tokens", self.feature_type)
        if tokens.num_tokens == 0:
            raise ValueError("tokens: expected at least one token to pool, got N = 0")
        glob = tokens.to_global()  # (..., N, C)
        if tokens.mask is None:
            pooled = glob.mean(dim=-2)
        else:
            m = tokens.mask[..., None]
            zero = torch.zeros((), dtype=glob.dtype, device=glob.device)
            total = torch.where(m, glob, zero).sum(dim=-2)
            pooled = total / m.sum(dim=-2).clamp_min(1).to(glob.dtype)
        return self.feature_type.split(pooled) if self.return_parts else pooled
