"""Equivariant layers on geometric tokens: Geometric Transform Attention and the SE(3) transformer.

* :class:`GTAttention`: multi-head Geometric Transform Attention (self- and cross-attention);
  :class:`GTAKeyCache` / :class:`DecoderMemoryCache`: keys/values of memory tokens prepared once.
* :class:`GeometricFeedForward`, :class:`GeometricLayerNorm`: token-wise layers on canonical features.
* :class:`GeometricTransformerEncoderLayer`, :class:`GeometricTransformerEncoder`,
  :class:`GeometricTransformerDecoderLayer`, :class:`GeometricTransformerDecoder`: pre-norm blocks and stacks,
  configured by one :class:`BlockConfig` (:class:`AttentionConfig`, :class:`FeedForwardConfig`).
* :class:`GlobalPool`: world-frame summary of a token set.
* :class:`SinusoidalTimeEmbedding`: the flow-matching time embedding.
* :mod:`geotok.nn.functional`: the primitives on raw tensors.

All are plain :class:`torch.nn.Module` objects that compose with ordinary PyTorch code.
"""

from __future__ import annotations

from geotok.nn import functional
from geotok.nn.attention import GTAKeyCache, GTAttention
from geotok.nn.config import AttentionConfig, BlockConfig, FeedForwardConfig
from geotok.nn.embedding import SinusoidalTimeEmbedding
from geotok.nn.feedforward import GeometricFeedForward
from geotok.nn.norm import GeometricLayerNorm
from geotok.nn.pooling import GlobalPool
from geotok.nn.transformer import (
    DecoderMemoryCache,
    GeometricTransformerDecoder,
    GeometricTransformerDecoderLayer,
    GeometricTransformerEncoder,
    GeometricTransformerEncoderLayer,
)

__all__ = [
    "GTAttention",
    "GTAKeyCache",
    "GeometricFeedForward",
    "GeometricLayerNorm",
    "AttentionConfig",
    "FeedForwardConfig",
    "BlockConfig",
    "GeometricTransformerEncoderLayer",
    "GeometricTransformerEncoder",
    "GeometricTransformerDecoderLayer",
    "GeometricTransformerDecoder",
    "DecoderMemoryCache",
    "GlobalPool",
    "SinusoidalTimeEmbedding",
    "functional",
]
