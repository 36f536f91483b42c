"""Type-aware layer normalization of canonical features."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geotok.features import FeatureType, as_feature_type
from geotok.nn.declared import DeclaredTypes
from geotok.tokens import GeometricTokens, check_tokens

__all__ = ["GeometricLayerNorm"]


class GeometricLayerNorm(DeclaredTypes, nn.Module):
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
        groups = [(b.slice.start, b.multiplicity, b.channel_dim) for b in ft.blocks() if b.kind != "scalars"]
        self._groups = tuple(groups)
        # The fused path (one reduction and one expansion for all groups together) works on the geometric part
        # x[..., scalars:] of width D: `_mean_matrix (D, G)` averages the squared components of group g's channels
        # (1/m on its components), `_component_group (D,)` and `_component_channel (D,)` name the group and the
        # channel (over all groups) of every component.
        width = ft.dim - ft.scalars
        mean_matrix = torch.zeros(width, len(groups))
        component_group, component_channel = [], []
        channel = 0
        for g, (start, m, w) in enumerate(groups):
            lo = start - ft.scalars
            mean_matrix[lo : lo + m * w, g] = 1.0 / m
            component_group += [g] * (m * w)
            component_channel += [channel + c for c in range(m) for _ in range(w)]
            channel += m
        self.register_buffer("_mean_matrix", mean_matrix, persistent=False)
        self.register_buffer("_component_group", torch.tensor(component_group, dtype=torch.long), persistent=False)
        self.register_buffer("_component_channel", torch.tensor(component_channel, dtype=torch.long), persistent=False)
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
        # About ten tensor operations whatever the number of groups (the per-group loop took ~13 per group): on a
        # CPU these small layers cost their operator overhead more than their arithmetic.
        ft = self.feature_type
        s = ft.scalars
        scalars = None
        if s:
            scalars = F.layer_norm(x[..., :s], (s,), self.scalar_weight, self.scalar_bias, self.eps)
        if not self._groups:
            return x if scalars is None else scalars
        geo = x[..., s:]  # (..., D)
        mean_sq = torch.matmul(geo * geo, self._mean_matrix.to(geo.dtype))  # (..., G): mean squared channel norm
        scale = torch.rsqrt(mean_sq + self.eps).index_select(-1, self._component_group)  # (..., D)
        if self.elementwise_affine:
            gains = torch.cat(tuple(self.gains)) if len(self.gains) > 1 else self.gains[0]
            scale = scale * gains.to(geo.dtype).index_select(0, self._component_channel)
        y = geo * scale
        return y if scalars is None else torch.cat((scalars, y), dim=-1)

    def forward(self, x: GeometricTokens | Tensor) -> GeometricTokens | Tensor:
        """Normalize the canonical features (tokens in, tokens out; tensor in, tensor out)."""
        if isinstance(x, Tensor):
            if x.shape[-1:] != (self.feature_type.dim,):
                raise ValueError(f"x: expected last dim {self.feature_type.dim}, got shape {tuple(x.shape)}")
            return self._normalize(x)
        check_tokens(x, "x", self.feature_type)
        return x.with_features(self._normalize(x.features))
