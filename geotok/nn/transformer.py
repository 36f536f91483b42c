"""Pre-norm SE(3) geometric transformer blocks and stacks (encoder and decoder).

Every block is residual in the canonical features, ``x + f(norm(x))``, and never changes the
tokens' poses or masks. The attention is :class:`~geotok.nn.GTAttention`, the feed-forward part a
:class:`~geotok.nn.GeometricFeedForward` and the normalization a
:class:`~geotok.nn.GeometricLayerNorm`, so whole stacks are SE(3)-equivariant: moving every pose
by one ``g`` leaves every output feature unchanged.

What a block is made of (heads, feed-forward width, dropout, ...) is one
:class:`~geotok.nn.BlockConfig`, given to a layer or a stack once; a stack builds every block
from the same value.
"""

from __future__ import annotations

import torch
from torch import nn

from geotok.features import FeatureType, as_feature_type
from geotok.groups.validation import check_int
from geotok.nn.attention import GTAKeyCache, GTAttention
from geotok.nn.config import BlockConfig, as_block_config
from geotok.nn.declared import DeclaredTypes
from geotok.nn.feedforward import GeometricFeedForward
from geotok.nn.norm import GeometricLayerNorm
from geotok.tokens import GeometricTokens, check_tokens

__all__ = [
    "GeometricTransformerEncoderLayer",
    "GeometricTransformerEncoder",
    "GeometricTransformerDecoderLayer",
    "GeometricTransformerDecoder",
    "DecoderMemoryCache",
]


class DecoderMemoryCache:
    """Cross-attention keys/values of every block of a :class:`GeometricTransformerDecoder` for one memory.

    Made by :meth:`GeometricTransformerDecoder.prepare_memory`; pass it in place of the memory
    tokens to the same decoder's :meth:`~GeometricTransformerDecoder.forward`. The result equals
    passing the memory tokens, without re-projecting them in every call.

    Attributes:
        layers: one :class:`~geotok.nn.GTAKeyCache` per block.
        batch_shape: batch shape of the memory tokens.
    """

    def __init__(self, layers: tuple[GTAKeyCache, ...], batch_shape: torch.Size, owner: nn.Module) -> None:
        self.layers = tuple(layers)
        self.batch_shape = torch.Size(batch_shape)
        self._owner_id = id(owner)

    def index_batch(self, index: torch.Tensor) -> "DecoderMemoryCache":
        """The caches of the batch elements ``index`` (1-D, repeats allowed), see :meth:`GTAKeyCache.index_batch`."""
        new = object.__new__(DecoderMemoryCache)
        new.layers = tuple(layer.index_batch(index) for layer in self.layers)
        new.batch_shape = torch.Size((index.shape[0],))
        new._owner_id = self._owner_id
        return new

    def __repr__(self) -> str:
        n = self.layers[0].num_tokens if self.layers else 0
        return f"DecoderMemoryCache(layers={len(self.layers)}, batch_shape={tuple(self.batch_shape)}, num_tokens={n})"


def _check_memory(memory: object, memory_type: FeatureType) -> None:
    if isinstance(memory, GTAKeyCache):
        return
    check_tokens(memory, "memory", memory_type)


def _attention(query_type: FeatureType, key_type: FeatureType, config: BlockConfig) -> GTAttention:
    """The block's GTA attention of ``query_type`` tokens to ``key_type`` tokens, from ``config.attention``."""
    a = config.attention
    return GTAttention(
        query_type,
        key_type,
        a.num_heads,
        head_type=a.head_type,
        point_similarity=a.point_similarity,
        distance_scale=a.distance_scale,
        learn_distance_scale=a.learn_distance_scale,
        dropout=a.dropout,
    )


def _feedforward(feature_type: FeatureType, config: BlockConfig) -> GeometricFeedForward:
    """The block's feed-forward network, from ``config.feedforward`` and ``config.dropout``."""
    f = config.feedforward
    return GeometricFeedForward(feature_type, f.hidden_dim, activation=f.activation, dropout=config.dropout)


class GeometricTransformerEncoderLayer(DeclaredTypes, nn.Module):
    """Pre-norm encoder block: GTA self-attention, then a token-wise feed-forward network.

    ``x = x + attn(norm1(x)); x = x + ffn(norm2(x))`` on the canonical features.

    Args:
        feature_type: type of the token features (input and output).
        config: the block's :class:`~geotok.nn.BlockConfig` (default ``BlockConfig()``: 8 heads,
            distance similarity, hidden width ``4 * feature_type.dim``, no dropout).

    Attributes:
        config: the :class:`~geotok.nn.BlockConfig` it was built from.
    """

    def __init__(self, feature_type: FeatureType | str, config: BlockConfig | None = None) -> None:
        super().__init__()
        self.feature_type = ft = as_feature_type(feature_type, "feature_type")
        self.config = config = as_block_config(config)
        self.norm1 = GeometricLayerNorm(ft, eps=config.norm_eps)
        self.self_attn = _attention(ft, ft, config)
        self.norm2 = GeometricLayerNorm(ft, eps=config.norm_eps)
        self.ffn = _feedforward(ft, config)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, tokens: GeometricTokens, *, causal: bool = False, causal_block: int = 1) -> GeometricTokens:
        """Tokens ``(..., N)`` -> tokens ``(..., N)`` with the same poses and mask.

        ``causal`` and ``causal_block`` are those of :meth:`GTAttention.forward`.
        """
        check_tokens(tokens, "tokens", self.feature_type)
        attended = self.self_attn(self.norm1(tokens), causal=causal, causal_block=causal_block)
        x = tokens.features + self.dropout(attended.features)
        h = tokens.with_features(x)
        x = x + self.dropout(self.ffn(self.norm2(h)).features)
        return tokens.with_features(x)


class GeometricTransformerEncoder(DeclaredTypes, nn.Module):
    """A stack of :class:`GeometricTransformerEncoderLayer` with an optional final norm.

    Args:
        feature_type: type of the token features.
        num_layers: number of blocks.
        config: the :class:`~geotok.nn.BlockConfig` of every block (default ``BlockConfig()``).
        final_norm: apply a :class:`~geotok.nn.GeometricLayerNorm` (``config.norm_eps``) after the last block.

    Attributes:
        config: the :class:`~geotok.nn.BlockConfig` of the blocks.

    Shapes:
        tokens ``(..., N)`` -> tokens ``(..., N)`` (same poses and mask).
    """

    def __init__(
        self,
        feature_type: FeatureType | str,
        num_layers: int,
        config: BlockConfig | None = None,
        *,
        final_norm: bool = True,
    ) -> None:
        super().__init__()
        self.feature_type = ft = as_feature_type(feature_type, "feature_type")
        self.config = config = as_block_config(config)
        num_layers = check_int(num_layers, "num_layers", minimum=1)
        self.layers = nn.ModuleList(GeometricTransformerEncoderLayer(ft, config) for _ in range(num_layers))
        self.norm = GeometricLayerNorm(ft, eps=config.norm_eps) if final_norm else nn.Identity()

    def forward(self, tokens: GeometricTokens, *, causal: bool = False, causal_block: int = 1) -> GeometricTokens:
        """Run all blocks (``causal`` and ``causal_block`` apply to every self-attention)."""
        check_tokens(tokens, "tokens", self.feature_type)
        for layer in self.layers:
            tokens = layer(tokens, causal=causal, causal_block=causal_block)
        return self.norm(tokens)


class GeometricTransformerDecoderLayer(DeclaredTypes, nn.Module):
    """Pre-norm decoder block: causal GTA self-attention, GTA cross-attention to memory tokens, FFN.

    ``x = x + self_attn(norm1(x)); x = x + cross_attn(norm2(x), memory); x = x + ffn(norm3(x))``.
    The memory (e.g. the encoder's output tokens) may have another feature type and its own mask.

    Args:
        feature_type: type of the decoded tokens (input and output).
        memory_type: type of the memory tokens (default ``feature_type``).
        config: the block's :class:`~geotok.nn.BlockConfig` (default ``BlockConfig()``); its
            ``attention`` configures both the self- and the cross-attention.
        causal: default for :meth:`forward`: token ``t`` attends to tokens ``<= t`` in self-attention.

    Attributes:
        config: the :class:`~geotok.nn.BlockConfig` it was built from.
    """

    input_type_attributes = ("feature_type", "memory_type")

    def __init__(
        self,
        feature_type: FeatureType | str,
        memory_type: FeatureType | str | None = None,
        config: BlockConfig | None = None,
        *,
        causal: bool = True,
    ) -> None:
        super().__init__()
        self.feature_type = ft = as_feature_type(feature_type, "feature_type")
        self.memory_type = ft if memory_type is None else as_feature_type(memory_type, "memory_type")
        self.config = config = as_block_config(config)
        self.causal = bool(causal)
        self.norm1 = GeometricLayerNorm(ft, eps=config.norm_eps)
        self.self_attn = _attention(ft, ft, config)
        self.norm2 = GeometricLayerNorm(ft, eps=config.norm_eps)
        self.cross_attn = _attention(ft, self.memory_type, config)
        self.norm3 = GeometricLayerNorm(ft, eps=config.norm_eps)
        self.ffn = _feedforward(ft, config)
        self.dropout = nn.Dropout(config.dropout)

    def prepare_memory(self, memory: GeometricTokens) -> GTAKeyCache:
        """The cross-attention keys/values of ``memory``, to pass as ``memory`` to :meth:`forward` repeatedly."""
        check_tokens(memory, "memory", self.memory_type)
        return self.cross_attn.precompute_keys(memory)

    def forward(
        self,
        tokens: GeometricTokens,
        memory: GeometricTokens | GTAKeyCache,
        *,
        causal: bool | None = None,
        causal_block: int = 1,
    ) -> GeometricTokens:
        """Tokens ``(..., N)`` attending to memory ``(..., M)`` -> tokens ``(..., N)``.

        Args:
            tokens: decoded tokens of ``feature_type``.
            memory: memory tokens of ``memory_type`` with the same batch shape, or their cache
                from :meth:`prepare_memory`.
            causal: override the constructor's ``causal``.
            causal_block: block size of the causal self-attention (see :meth:`GTAttention.forward`):
                with ``A`` streams interleaved time-major, ``A`` lets every stream see all streams'
                current step.
        """
        check_tokens(tokens, "tokens", self.feature_type)
        _check_memory(memory, self.memory_type)
        causal = self.causal if causal is None else bool(causal)
        attended = self.self_attn(self.norm1(tokens), causal=causal, causal_block=causal_block)
        x = tokens.features + self.dropout(attended.features)
        h = tokens.with_features(x)
        x = x + self.dropout(self.cross_attn(self.norm2(h), memory).features)
        h = tokens.with_features(x)
        x = x + self.dropout(self.ffn(self.norm3(h)).features)
        return tokens.with_features(x)


class GeometricTransformerDecoder(DeclaredTypes, nn.Module):
    """A stack of :class:`GeometricTransformerDecoderLayer` with an optional final norm.

    Args:
        feature_type: type of the decoded tokens.
        num_layers: number of blocks.
        memory_type: type of the memory tokens (default ``feature_type``).
        config: the :class:`~geotok.nn.BlockConfig` of every block (default ``BlockConfig()``).
        causal: default causal self-attention.
        final_norm: apply a :class:`~geotok.nn.GeometricLayerNorm` (``config.norm_eps``) after the last block.

    Attributes:
        config: the :class:`~geotok.nn.BlockConfig` of the blocks.

    Shapes:
        tokens ``(..., N)``, memory ``(..., M)`` -> tokens ``(..., N)`` (same poses and mask).
    """

    input_type_attributes = ("feature_type", "memory_type")

    def __init__(
        self,
        feature_type: FeatureType | str,
        num_layers: int,
        memory_type: FeatureType | str | None = None,
        config: BlockConfig | None = None,
        *,
        causal: bool = True,
        final_norm: bool = True,
    ) -> None:
        super().__init__()
        self.feature_type = ft = as_feature_type(feature_type, "feature_type")
        self.memory_type = ft if memory_type is None else as_feature_type(memory_type, "memory_type")
        self.config = config = as_block_config(config)
        self.causal = bool(causal)
        self.layers = nn.ModuleList(
            GeometricTransformerDecoderLayer(ft, self.memory_type, config, causal=causal)
            for _ in range(check_int(num_layers, "num_layers", minimum=1))
        )
        self.norm = GeometricLayerNorm(ft, eps=config.norm_eps) if final_norm else nn.Identity()

    def prepare_memory(self, memory: GeometricTokens) -> DecoderMemoryCache:
        """Project and fold the memory's cross-attention keys/values of every block once.

        ``dec(tokens, dec.prepare_memory(memory))`` equals ``dec(tokens, memory)``. Reuse the cache
        while the memory and the weights stay the same, e.g. over the integration steps of a
        flow-matching sampler (RAVEN's decoder runs 10 times against the same encoder tokens).
        A cache used after an in-place weight update (optimizer step) raises ``ValueError``.

        Args:
            memory: tokens ``(..., M)`` of ``memory_type``.

        Returns:
            A :class:`DecoderMemoryCache`.
        """
        check_tokens(memory, "memory", self.memory_type)
        caches = tuple(layer.prepare_memory(memory) for layer in self.layers)
        return DecoderMemoryCache(caches, memory.batch_shape, self)

    def forward(
        self,
        tokens: GeometricTokens,
        memory: GeometricTokens | DecoderMemoryCache,
        *,
        causal: bool | None = None,
        causal_block: int = 1,
    ) -> GeometricTokens:
        """Run all blocks against ``memory`` (``causal`` overrides the constructor's default).

        Args:
            tokens: decoded tokens ``(..., N)`` of ``feature_type``.
            memory: memory tokens ``(..., M)`` of ``memory_type``, or their
                :class:`DecoderMemoryCache` from :meth:`prepare_memory`.
            causal: override the constructor's ``causal``.
            causal_block: block size of the causal self-attention of every block.
        """
        check_tokens(tokens, "tokens", self.feature_type)
        if isinstance(memory, DecoderMemoryCache):
            if memory._owner_id != id(self) or len(memory.layers) != len(self.layers):
                raise ValueError("memory: this DecoderMemoryCache was made by another decoder")
            per_layer: list[GeometricTokens | GTAKeyCache] = list(memory.layers)
        else:
            check_tokens(memory, "memory", self.memory_type)
            per_layer = [memory] * len(self.layers)
        for layer, mem in zip(self.layers, per_layer):
            tokens = layer(tokens, mem, causal=causal, causal_block=causal_block)
        return self.norm(tokens)
