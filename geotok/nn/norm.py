"""Type-aware layer normalization of canonical features."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geotok.features import FeatureType
from geotok.nn.attention import as_feature_type, check_tokens
from geotok.tokens import GeometricTokens

__all__ = ["GeometricLayerNorm"]


class GeometricLayerNorm(nn.Module):
    r"""Layer normalization that respects the kinds of channels of a :class:`FeatureType`.

    * scalars: :func:`torch.nn.functional.layer_norm` over the scalar channels (learnable weight and
      bias when ``elementwise_affine``);
    * vectors, points and each irreps degree: every group of channels is divided by the RMS of its
      channel norms, :math:`x_c / \sqrt{\tfrac{1}{m}\sum_{c'} \lVert x_{c'}\rVert^2 + \epsilon}`, then
      multiplied by a learnable gain per channel (no bias and no centring, which would mix the
      components of a channel).

    The features are canonical (expressed in each token's frame, invariant under the global
    action), so *any* function of them is equivariant; the per-kind treatment only keeps the
    geometric meaning of the channels: a normalized vector channel is still a multiple of the
    original one, and points stay points of the token's frame scaled about its origin.

    Args:
        feature_type: type of the features.
        eps: added under the square roots.
        elementwise_affine: learnable scalar weight/bias and per-channel gains.

    Shapes:
        Tokens (features ``(..., N, C)``) or a plain tensor ``(..., C)``, ``C = feature_type.dim``;
        the output has the same type and shape.
    """

    def __init__(self, feature_type: FeatureType | str, *, eps: float = 1e-5, elementwise_affine: bool = True) -> None:
        super().__init__()
        self.feature_type = ft = as_feature_type(feature_type, "feature_type")
        if not float(eps) > 0:
            raise ValueError(f"eps: expected a positive number, got {eps}")
        self.eps = float(eps)
        self.elementwise_affine = elementwise_affine
        # (start, multiplicity, width of one channel) for every group normalized by the RMS of norms
        groups: list[tuple[int, int, int]] = []
        off = ft.scalars
        if ft.vectors:
            groups.append((off, ft.vectors, 3))
        off += 3 * ft.vectors
        if ft.points:
            groups.append((off, ft.points, 3))
        off += 3 * ft.points
        for l, m in ft.irreps:
            groups.append((off, m, 2 * l + 1))
            off += m * (2 * l + 1)
        self._groups = tuple(groups)
        if elementwise_affine:
            self.scalar_weight = nn.Parameter(torch.ones(ft.scalars))
            self.scalar_bias = nn.Parameter(torch.zeros(ft.scalars))
            self.gains = nn.ParameterList([nn.Parameter(torch.ones(m)) for _, m, _ in groups])
        else:
            self.register_parameter("scalar_weight", None)
            self.register_parameter("scalar_bias", None)
            self.gains = nn.ParameterList()

    def extra_repr(self) -> str:
        return f"{str(self.feature_type)!r}, eps={self.eps}, elementwise_affine={self.elementwise_affine}"

    def _normalize(self, x: Tensor) -> Tensor:
        ft = self.feature_type
        parts: list[Tensor] = []
        if ft.scalars:
            scalars = x[..., : ft.scalars]
            parts.append(F.layer_norm(scalars, (ft.scalars,), self.scalar_weight, self.scalar_bias, self.eps))
        for idx, (start, m, w) in enumerate(self._groups):
            block = x[..., start : start + m * w].unflatten(-1, (m, w))
            rms = (block.square().sum(dim=-1).mean(dim=-1, keepdim=True) + self.eps).rsqrt()  # (..., 1)
            y = block * rms[..., None]
            if self.elementwise_affine:
                y = y * self.gains[idx].to(y.dtype)[:, None]
            parts.append(y.flatten(-2))
        if not parts:
            return x
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def forward(self, x: GeometricTokens | Tensor) -> GeometricTokens | Tensor:
        """Normalize the canonical features (tokens in, tokens out; tensor in, tensor out)."""
        if isinstance(x, Tensor):
            if x.shape[-1:] != (self.feature_type.dim,):
                raise ValueError(f"x: expected last dim {self.feature_type.dim}, got shape {tuple(x.shape)}")
            return self._normalize(x)
        check_tokens(x, "x", self.feature_type)
        return x.with_features(self._normalize(x.features))
