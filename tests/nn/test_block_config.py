"""BlockConfig / AttentionConfig / FeedForwardConfig: checked values, and the layers built from them.

The layers and stacks of ``geotok.nn.transformer`` take one :class:`~geotok.nn.BlockConfig`; a
block built from any valid configuration is SE(3)-equivariant, reflects every field, and keeps the
state-dict keys that checkpoints written before the configuration existed carry.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.nn import (
    AttentionConfig,
    BlockConfig,
    FeedForwardConfig,
    GeometricTransformerDecoder,
    GeometricTransformerDecoderLayer,
    GeometricTransformerEncoder,
    GeometricTransformerEncoderLayer,
)
from geotok.testing import assert_equivariant
from geotok.testing import strategies as gst
from geotok.testing.strategies import feature_types, global_elements, token_sets
from nn_strategies import random_init

ACTIVATIONS = {"gelu": torch.nn.GELU, "relu": torch.nn.ReLU, "silu": torch.nn.SiLU, "mish": torch.nn.Mish}


@st.composite
def block_configs(draw, num_heads: int, point_similarity: str = "distance") -> BlockConfig:
    """Any valid block configuration with ``num_heads`` heads."""
    attention = AttentionConfig(
        num_heads,
        point_similarity=point_similarity,
        distance_scale=draw(st.floats(0.05, 5.0)),
        learn_distance_scale=draw(st.booleans()),
        dropout=draw(st.floats(0.0, 0.9)),
    )
    feedforward = FeedForwardConfig(draw(st.none() | st.integers(1, 12)), activation=draw(st.sampled_from(sorted(ACTIVATIONS))))
    return BlockConfig(attention, feedforward, dropout=draw(st.floats(0.0, 0.9)), norm_eps=draw(st.floats(1e-8, 1e-2)))


def _assert_built_from(layer: torch.nn.Module, config: BlockConfig) -> None:
    """Every field of ``config`` is what the block's modules use."""
    ft = layer.feature_type
    assert layer.config is config
    attns = [layer.self_attn] + ([layer.cross_attn] if hasattr(layer, "cross_attn") else [])
    for attn in attns:
        a = config.attention
        assert attn.num_heads == a.num_heads and attn.point_similarity == a.point_similarity
        assert attn.head_type == (a.head_type or ft.per_head(a.num_heads)) and attn.dropout == a.dropout
        assert attn.log_distance_scale.requires_grad == a.learn_distance_scale
        gamma = attn.distance_scale.detach().double()  # one per head
        torch.testing.assert_close(gamma, torch.full((a.num_heads,), float(a.distance_scale), dtype=torch.float64))
    f = config.feedforward
    assert layer.ffn.hidden_dim == (4 * ft.dim if f.hidden_dim is None else f.hidden_dim)
    assert isinstance(layer.ffn.net[1], ACTIVATIONS[f.activation]) and layer.ffn.net[2].p == config.dropout
    assert layer.dropout.p == config.dropout
    norms = [m for name, m in layer.named_children() if name.startswith("norm")]
    assert len(norms) == len(attns) + 1 and all(n.eps == config.norm_eps for n in norms)


# -- the values -----------------------------------------------------------------------------------


def test_defaults_are_those_of_the_layers_before_the_config():
    block = BlockConfig()
    assert block.attention == AttentionConfig(8, None, "distance", 1.0, True, 0.0)
    assert block.feedforward == FeedForwardConfig(None, "gelu")
    assert (block.dropout, block.norm_eps) == (0.0, 1e-5)


def test_configs_are_frozen_values():
    a = BlockConfig(AttentionConfig(4, head_type="2s+1v"), FeedForwardConfig(32), dropout=0.1)
    assert a.attention.head_type == FeatureType(2, 1)  # the string form is stored parsed
    assert a == BlockConfig(AttentionConfig(4, head_type=FeatureType(2, 1)), FeedForwardConfig(32), dropout=0.1)
    assert hash(a) == hash(dataclasses.replace(a))
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.dropout = 0.2  # type: ignore[misc]
    b = dataclasses.replace(a, dropout=0.0)
    assert b.dropout == 0.0 and b.attention is a.attention and a.dropout == 0.1
    with pytest.raises(ValueError, match="num_heads: expected a positive int, got 0"):
        dataclasses.replace(a.attention, num_heads=0)  # replace checks again


BAD = [
    (lambda: AttentionConfig(0), ValueError, "num_heads: expected a positive int, got 0"),
    (lambda: AttentionConfig(2.0), ValueError, "num_heads: expected a positive int, got 2.0"),  # type: ignore[arg-type]
    (lambda: AttentionConfig(True), ValueError, "num_heads: expected a positive int, got True"),
    (lambda: AttentionConfig(head_type=3), TypeError, "head_type: expected a FeatureType, its string form or None, got int"),  # type: ignore[arg-type]
    (lambda: AttentionConfig(head_type=FeatureType()), ValueError, "head_type: expected at least one channel per head"),
    (lambda: AttentionConfig(point_similarity="cos"), ValueError, r"point_similarity: expected one of \('distance', 'dot'\), got 'cos'"),
    (lambda: AttentionConfig(distance_scale=0.0), ValueError, "distance_scale: expected a positive finite number, got 0.0"),
    (lambda: AttentionConfig(distance_scale=float("inf")), ValueError, "distance_scale: expected a positive finite number, got inf"),
    (lambda: AttentionConfig(learn_distance_scale=1), TypeError, "learn_distance_scale: expected a bool, got 1"),  # type: ignore[arg-type]
    (lambda: AttentionConfig(dropout=1.0), ValueError, r"dropout: expected a probability in \[0, 1\), got 1.0"),
    (lambda: AttentionConfig(dropout="0.1"), ValueError, r"dropout: expected a probability in \[0, 1\), got '0.1'"),  # type: ignore[arg-type]
    (lambda: FeedForwardConfig(0), ValueError, "hidden_dim: expected a positive int, got 0"),
    (lambda: FeedForwardConfig(8.5), ValueError, "hidden_dim: expected a positive int, got 8.5"),  # type: ignore[arg-type]
    (lambda: FeedForwardConfig(activation="tanh"), ValueError, r"activation: expected one of \['gelu', 'mish', 'relu', 'silu'\], got 'tanh'"),
    (lambda: FeedForwardConfig(activation=torch.nn.GELU), TypeError, "activation: expected an activation name"),  # type: ignore[arg-type]
    (lambda: BlockConfig(dropout=-0.1), ValueError, r"dropout: expected a probability in \[0, 1\), got -0.1"),
    (lambda: BlockConfig(norm_eps=0), ValueError, "norm_eps: expected a positive finite number, got 0"),
    (lambda: BlockConfig(attention={"num_heads": 2}), TypeError, "attention: expected an AttentionConfig, got dict"),  # type: ignore[arg-type]
    (lambda: BlockConfig(feedforward=AttentionConfig()), TypeError, "feedforward: expected a FeedForwardConfig, got AttentionConfig"),  # type: ignore[arg-type]
]


@pytest.mark.parametrize("make, error, message", BAD)
def test_bad_values_name_the_field(make, error, message):
    with pytest.raises(error, match=f"^{message}"):
        make()


def test_layers_refuse_what_is_not_a_block_config():
    ft = FeatureType(4, 2, 2)
    for make in (
        lambda c: GeometricTransformerEncoderLayer(ft, c),
        lambda c: GeometricTransformerEncoder(ft, 1, c),
        lambda c: GeometricTransformerDecoderLayer(ft, None, c),
        lambda c: GeometricTransformerDecoder(ft, 1, None, c),
    ):
        with pytest.raises(TypeError, match="config: expected a BlockConfig or None, got AttentionConfig"):
            make(AttentionConfig(2))
    # what depends on the feature type is checked by the layer
    with pytest.raises(ValueError, match="num_heads"):
        GeometricTransformerEncoderLayer(ft, BlockConfig(AttentionConfig(3)))


# -- the layers built from it ---------------------------------------------------------------------


@settings(max_examples=10, deadline=None)
@given(
    data=st.data(), heads=st.integers(1, 2), mode=st.sampled_from(["distance", "dot"]),
    dtype=st.sampled_from([torch.float64, torch.float32]), seed=gst.seeds(),
)  # fmt: skip
def test_blocks_built_from_any_config_are_equivariant(data, heads, mode, dtype, seed):
    config = data.draw(block_configs(heads, mode))
    ft, mt = data.draw(feature_types(heads)), data.draw(feature_types(heads))
    tokens = data.draw(token_sets(ft, (2,), 3, dtype, mask=True))
    memory = data.draw(token_sets(mt, (2,), 4, dtype, mask=True))
    if mode == "distance":
        g = data.draw(global_elements(dtype))
    else:  # the dot similarity is only rotation-equivariant
        g = data.draw(gst.se3_elements(translation_kinds=("zero",)))
    enc = GeometricTransformerEncoderLayer(ft, config)
    dec = GeometricTransformerDecoderLayer(ft, mt, config, causal=data.draw(st.booleans()))
    _assert_built_from(enc, config)
    _assert_built_from(dec, config)
    enc, dec = random_init(enc, dtype, seed), random_init(dec, dtype, seed)  # eval(): dropout off
    assert_equivariant(enc, (tokens,), "tokens", "tokens", g=g)
    assert_equivariant(dec, (tokens, memory), "tokens", "tokens", g=g)


@settings(max_examples=5, deadline=None)
@given(data=st.data(), seed=gst.seeds())
def test_a_stack_builds_every_block_and_its_final_norm_from_one_config(data, seed):
    config = data.draw(block_configs(2))
    ft = data.draw(feature_types(2))
    enc = GeometricTransformerEncoder(ft, 2, config)
    dec = GeometricTransformerDecoder(ft, 2, FeatureType(2, 2, 2), config=config)
    for stack in (enc, dec):
        assert stack.config is config and len(stack.layers) == 2
        for layer in stack.layers:
            _assert_built_from(layer, config)
        assert stack.norm.eps == config.norm_eps
    assert GeometricTransformerEncoder(ft, 1, config, final_norm=False).norm.__class__ is torch.nn.Identity
    tokens = data.draw(token_sets(ft, (2,), 3, torch.float64))
    memory = data.draw(token_sets(FeatureType(2, 2, 2), (2,), 4, torch.float64, mask=True))
    enc, dec = random_init(enc, torch.float64, seed), random_init(dec, torch.float64, seed)
    assert_equivariant(enc, (tokens,), "tokens", "tokens")
    assert_equivariant(dec, (tokens, memory), "tokens", "tokens")


# the state-dict keys of a one-block decoder as checkpoints written before BlockConfig carry them
DECODER_KEYS = [
    f"layers.0.{k}"
    for k in (
        [f"norm1.{p}" for p in ("scalar_weight", "scalar_bias", "gains.0", "gains.1")]
        + ["self_attn.log_distance_scale"]
        + [f"self_attn.{m}_proj.{p}" for m in ("q", "k", "v", "out") for p in ("weight", "bias")]
        + [f"norm2.{p}" for p in ("scalar_weight", "scalar_bias", "gains.0", "gains.1")]
        + ["cross_attn.log_distance_scale"]
        + [f"cross_attn.{m}_proj.{p}" for m in ("q", "k", "v", "out") for p in ("weight", "bias")]
        + [f"norm3.{p}" for p in ("scalar_weight", "scalar_bias", "gains.0", "gains.1")]
        + ["ffn.net.0.weight", "ffn.net.0.bias", "ffn.net.3.weight", "ffn.net.3.bias"]
    )
] + [f"norm.{p}" for p in ("scalar_weight", "scalar_bias", "gains.0", "gains.1")]


@pytest.mark.parametrize("learn", [True, False])
def test_state_dict_keys_are_those_of_older_checkpoints(learn):
    ft = FeatureType(4, 2, 2)
    block = BlockConfig(AttentionConfig(2, learn_distance_scale=learn), FeedForwardConfig(8))
    dec = GeometricTransformerDecoder(ft, 1, config=block)
    assert list(dec.state_dict()) == DECODER_KEYS
    enc = GeometricTransformerEncoder(ft, 1, block)
    assert list(enc.state_dict()) == [k for k in DECODER_KEYS if "cross_attn" not in k and "norm3" not in k]
