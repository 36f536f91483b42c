"""Sinusoidal embedding of the flow-matching time."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["SinusoidalTimeEmbedding"]


class SinusoidalTimeEmbedding(nn.Module):
    r"""Sinusoidal embedding of a time ``t`` (typically in ``[0, 1]``), scaled first.

    As in PointFlowMatch and the RAVEN decoder, the time is multiplied by ``scale`` (default 20)
    before the transformer-style embedding of Diffusion Policy's ``SinusoidalPosEmb``:

    .. math::

       e(t) = [\sin(s t \omega_0), \dots, \sin(s t \omega_{h-1}), \cos(s t \omega_0), \dots,
               \cos(s t \omega_{h-1})],\qquad \omega_k = \text{max\_period}^{-k/(h-1)},\ h = \text{dim}/2

    It has no parameters. Times are scalars: invariant under every geometric action.

    Args:
        dim: embedding width (even, ``>= 2``).
        scale: factor applied to ``t`` first.
        max_period: longest period of the frequencies.

    Shapes:
        ``t``: ``(...)`` (or a Python number) -> ``(..., dim)`` in ``t``'s floating dtype
        (float32 for integer input).
    """

    def __init__(self, dim: int, scale: float = 20.0, max_period: float = 10000.0) -> None:
        super().__init__()
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 2 or dim % 2:
            raise ValueError(f"dim: expected an even int >= 2, got {dim!r}")
        if not (math.isfinite(float(scale)) and float(scale) > 0):
            raise ValueError(f"scale: expected a positive finite number, got {scale}")
        if not float(max_period) > 1:
            raise ValueError(f"max_period: expected a number > 1, got {max_period}")
        self.dim = dim
        self.scale = float(scale)
        self.max_period = float(max_period)
        half = dim // 2
        exponent = torch.arange(half, dtype=torch.float64) / max(half - 1, 1)
        self.register_buffer("frequencies", torch.exp(-math.log(self.max_period) * exponent), persistent=False)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, scale={self.scale}, max_period={self.max_period}"

    def forward(self, t: Tensor | float) -> Tensor:
        """Embed times ``t`` ``(...)`` -> ``(..., dim)``."""
        if not isinstance(t, Tensor):
            t = torch.as_tensor(t, dtype=torch.float32, device=self.frequencies.device)
        if not t.is_floating_point():
            t = t.to(torch.float32)
        arg = (t * self.scale)[..., None] * self.frequencies.to(dtype=t.dtype, device=t.device)
        return torch.cat([arg.sin(), arg.cos()], dim=-1)
