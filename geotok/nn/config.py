"""Configuration of a transformer block: attention, feed-forward network, residual dropout, norms.

The encoder/decoder layers and stacks of :mod:`geotok.nn.transformer` take one
:class:`BlockConfig` instead of a list of keyword arguments, so a model builds the block it wants
once and passes the same value to every stack (GATr passes its ``SelfAttentionConfig`` and
``MLPConfig`` down in the same way)::

    block = BlockConfig(AttentionConfig(num_heads=4), FeedForwardConfig(hidden_dim=128), dropout=0.1)
    encoder = GeometricTransformerEncoder("16s+8v+8p", 2, block)
    decoder = GeometricTransformerDecoder("16s+8v+8p", 4, config=block)

The three classes are frozen dataclasses: values that compare equal build the same modules, and
:func:`dataclasses.replace` gives a variant (``replace(block, dropout=0.0)``). Every field is
checked when the value is made, with errors of the form ``name: expected ..., got ...``
(``TypeError`` for a value of the wrong kind, ``ValueError`` for one out of range). What
depends on the feature type (whether ``num_heads`` divides its channels, whether ``head_type``
fits) is checked by the layer that receives the configuration.
"""

from __future__ import annotations

import math
from numbers import Real
from dataclasses import dataclass, field

from geotok.features import FeatureType
from geotok.nn.feedforward import make_activation
from geotok.nn.functional import POINT_SIMILARITIES

__all__ = ["AttentionConfig", "FeedForwardConfig", "BlockConfig"]


def _positive_int(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")


def _probability(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, Real) or not 0.0 <= value < 1.0:
        raise ValueError(f"{name}: expected a probability in [0, 1), got {value!r}")


def _positive_finite(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, Real) or not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")


def _flag(value: object, name: str) -> None:
    if not isinstance(value, bool):
        raise TypeError(f"{name}: expected a bool, got {value!r}")


@dataclass(frozen=True)
class AttentionConfig:
    """The Geometric Transform Attention of a block (see :class:`~geotok.nn.GTAttention`).

    A decoder block uses it for its self- and its cross-attention.

    Attributes:
        num_heads: attention heads.
        head_type: per-head feature type, a :class:`~geotok.features.FeatureType` or its string
            form (stored parsed); ``None``: the block's ``feature_type.per_head(num_heads)``.
        point_similarity: ``"distance"`` (exact SE(3) equivariance) or ``"dot"`` (rotations only).
        distance_scale: initial ``gamma`` of the distance term.
        learn_distance_scale: learn ``gamma``.
        dropout: dropout on the attention weights (training only).
    """

    num_heads: int = 8
    head_type: FeatureType | None = None
    point_similarity: str = "distance"
    distance_scale: float = 1.0
    learn_distance_scale: bool = True
    dropout: float = 0.0

    def __post_init__(self) -> None:
        _positive_int(self.num_heads, "num_heads")
        if isinstance(self.head_type, str):
            object.__setattr__(self, "head_type", FeatureType.parse(self.head_type))
        if self.head_type is not None:
            if not isinstance(self.head_type, FeatureType):
                raise TypeError(
                    f"head_type: expected a FeatureType, its string form or None, got {type(self.head_type).__name__}"
                )
            if self.head_type.dim == 0:
                raise ValueError(f"head_type: expected at least one channel per head, got {str(self.head_type)!r}")
        if self.point_similarity not in POINT_SIMILARITIES:
            raise ValueError(f"point_similarity: expected one of {POINT_SIMILARITIES}, got {self.point_similarity!r}")
        _positive_finite(self.distance_scale, "distance_scale")
        _flag(self.learn_distance_scale, "learn_distance_scale")
        _probability(self.dropout, "dropout")


@dataclass(frozen=True)
class FeedForwardConfig:
    """The token-wise feed-forward network of a block (see :class:`~geotok.nn.GeometricFeedForward`).

    Attributes:
        hidden_dim: width of the hidden layer; ``None``: ``4 * feature_type.dim`` of the block.
        activation: ``"gelu"``, ``"relu"``, ``"silu"`` or ``"mish"``.
    """

    hidden_dim: int | None = None
    activation: str = "gelu"

    def __post_init__(self) -> None:
        if self.hidden_dim is not None:
            _positive_int(self.hidden_dim, "hidden_dim")
        if not isinstance(self.activation, str):
            raise TypeError(f"activation: expected an activation name, got {self.activation!r}")
        make_activation(self.activation)  # raises "activation: expected one of [...], got ..."


@dataclass(frozen=True)
class BlockConfig:
    """One pre-norm transformer block: its attention, its feed-forward network, dropout and norms.

    Attributes:
        attention: the :class:`AttentionConfig` (default: 8 heads, distance similarity).
        feedforward: the :class:`FeedForwardConfig` (default: hidden width ``4 * dim``, GELU).
        dropout: dropout on every residual branch and after the feed-forward activation
            (training only); the attention weights have their own, ``attention.dropout``.
        norm_eps: epsilon of the block's :class:`~geotok.nn.GeometricLayerNorm` layers (and of a
            stack's final norm).
    """

    attention: AttentionConfig = field(default_factory=AttentionConfig)
    feedforward: FeedForwardConfig = field(default_factory=FeedForwardConfig)
    dropout: float = 0.0
    norm_eps: float = 1e-5

    def __post_init__(self) -> None:
        if not isinstance(self.attention, AttentionConfig):
            raise TypeError(f"attention: expected an AttentionConfig, got {type(self.attention).__name__}")
        if not isinstance(self.feedforward, FeedForwardConfig):
            raise TypeError(f"feedforward: expected a FeedForwardConfig, got {type(self.feedforward).__name__}")
        _probability(self.dropout, "dropout")
        _positive_finite(self.norm_eps, "norm_eps")


def as_block_config(config: BlockConfig | None, name: str = "config") -> BlockConfig:
    """``config``, or the default :class:`BlockConfig` for ``None``; ``TypeError`` naming ``name`` otherwise."""
    if config is None:
        return BlockConfig()
    if not isinstance(config, BlockConfig):
        raise TypeError(f"{name}: expected a BlockConfig or None, got {type(config).__name__}")
    return config
