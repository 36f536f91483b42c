"""Whole encoder and decoder stacks: SE(3) equivariance, global-frame outputs, training steps."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import (
    AttentionConfig,
    BlockConfig,
    FeedForwardConfig,
    GeometricTransformerDecoder,
    GeometricTransformerDecoderLayer,
    GeometricTransformerEncoder,
    GeometricTransformerEncoderLayer,
    GlobalPool,
)
from geotok.testing import assert_equivariant
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens
from geotok.testing.strategies import feature_types, global_elements, token_sets
from nn_strategies import random_init

DTYPES = st.sampled_from([torch.float64, torch.float32])
MODES = st.sampled_from(["distance", "dot"])


def _block(heads: int, *, point_similarity: str = "distance") -> BlockConfig:
    """``heads`` heads, feed-forward width 16."""
    return BlockConfig(AttentionConfig(heads, point_similarity=point_similarity), FeedForwardConfig(16))


@settings(max_examples=20)
@given(
    data=st.data(), dtype=DTYPES, heads=st.integers(1, 2), layers=st.integers(1, 2), n=st.integers(1, 5),
    masked=st.booleans(), seed=gst.seeds(),
)  # fmt: skip
def test_encoder_stack_is_equivariant(data, dtype, heads, layers, n, masked, seed):
    ft = data.draw(feature_types(heads))
    batch = data.draw(gst.batch_shapes(min_dims=0, max_dims=2, max_side=2))
    tokens = data.draw(token_sets(ft, batch, n, dtype, mask=masked))
    g = data.draw(global_elements(dtype))
    enc = random_init(GeometricTransformerEncoder(ft, layers, _block(heads)), dtype, seed)
    out = enc(tokens)
    assert out.poses is tokens.poses and out.mask is tokens.mask
    assert_equivariant(enc, (tokens,), "tokens", "tokens", g=g)


@settings(max_examples=15)
@given(data=st.data(), dtype=DTYPES, seed=gst.seeds())
def test_encoder_then_global_pool_transforms_with_g(data, dtype, seed):
    ft = data.draw(feature_types(2))
    tokens = data.draw(token_sets(ft, (2,), 4, dtype))
    g = data.draw(global_elements(dtype))
    enc = random_init(GeometricTransformerEncoder(ft, 2, _block(2)), dtype, seed)
    pool = GlobalPool(ft)
    assert_equivariant(lambda t: pool(enc(t)), (tokens,), "tokens", ft, g=g)


@settings(max_examples=20)
@given(
    data=st.data(), dtype=DTYPES, heads=st.integers(1, 2), n=st.integers(1, 4), m=st.integers(1, 5),
    mode=MODES, seed=gst.seeds(),
)  # fmt: skip
def test_decoder_stack_is_equivariant(data, dtype, heads, n, m, mode, seed):
    ft = data.draw(feature_types(heads))
    mt = data.draw(feature_types(heads))
    batch = data.draw(gst.batch_shapes(min_dims=1, max_dims=2, max_side=2))
    tokens = data.draw(token_sets(ft, batch, n, dtype))
    memory = data.draw(token_sets(mt, batch, m, dtype, mask=True))
    if mode == "distance":
        g = data.draw(global_elements(dtype))
    else:  # the dot similarity is only rotation-equivariant
        g = data.draw(gst.se3_elements(translation_kinds=("zero",)))
    dec = random_init(GeometricTransformerDecoder(ft, 2, mt, _block(heads, point_similarity=mode)), dtype, seed)
    assert dec.causal
    out = dec(tokens, memory)
    assert out.features.shape == tokens.features.shape and torch.isfinite(out.features).all()
    assert_equivariant(dec, (tokens, memory), "tokens", "tokens", g=g)


@settings(max_examples=10)
@given(data=st.data(), seed=gst.seeds())
def test_dropout_in_training_keeps_equivariance_for_a_fixed_seed(data, seed):
    ft = data.draw(feature_types(2))
    tokens = data.draw(token_sets(ft, (2,), 5, torch.float64))
    g = data.draw(global_elements(torch.float64))
    block = BlockConfig(AttentionConfig(2, dropout=0.3), FeedForwardConfig(16), dropout=0.3)
    enc = GeometricTransformerEncoder(ft, 2, block)
    enc = random_init(enc, torch.float64, seed).train()

    def run(t: GeometricTokens) -> GeometricTokens:
        torch.manual_seed(1234)
        return enc(t)

    a, b = run(tokens), enc(tokens)
    assert not torch.allclose(a.features, b.features)  # dropout is active in training
    assert_equivariant(run, (tokens,), "tokens", "tokens", g=g)
    enc.eval()
    assert torch.equal(enc(tokens).features, enc(tokens).features)


def test_stacks_train_with_ordinary_pytorch():
    torch.manual_seed(0)
    ft = FeatureType(8, 4, 4)
    act = FeatureType(4, 2, 2)
    enc = GeometricTransformerEncoder(ft, 2, BlockConfig(AttentionConfig(4)))
    dec = GeometricTransformerDecoder(act, 2, ft, BlockConfig(AttentionConfig(2)))
    head = torch.nn.Linear(act.dim, 3)
    opt = torch.optim.AdamW([*enc.parameters(), *dec.parameters(), *head.parameters()], lr=1e-3)
    obs = GeometricTokens(torch.randn(3, 6, ft.dim), SE3.random((3, 6)), ft, torch.rand(3, 6) > 0.2)
    queries = GeometricTokens(torch.randn(3, 5, act.dim), SE3.random((3, 1)).expand(3, 5), act)
    target = torch.randn(3, 5, 3)
    losses = []
    for _ in range(5):
        pred = head(dec(queries, enc(obs)).features)
        loss = torch.nn.functional.mse_loss(pred, target)
        opt.zero_grad()
        loss.backward()
        for p in [*enc.parameters(), *dec.parameters()]:
            assert p.grad is not None and torch.isfinite(p.grad).all()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]


def test_layer_errors_name_the_argument():
    ft = FeatureType(4, 2, 2)
    with pytest.raises(ValueError, match="num_layers: expected a positive int, got 0"):
        GeometricTransformerEncoder(ft, 0)
    with pytest.raises(TypeError, match="config: expected a BlockConfig or None, got int"):
        GeometricTransformerEncoderLayer(ft, 2)  # type: ignore[arg-type]  # the old positional num_heads
    with pytest.raises(ValueError, match="scalars = 4 is not divisible by num_heads = 8"):
        GeometricTransformerEncoder(ft, 1)  # the default block has 8 heads: the layer checks the fit
    layer = GeometricTransformerDecoderLayer(ft, FeatureType(2), _block(2))
    tokens = GeometricTokens(torch.randn(1, 3, ft.dim), SE3.random((1, 3)), ft)
    with pytest.raises(ValueError, match="memory"):
        layer(tokens, tokens)
    with pytest.raises(TypeError, match="tokens"):
        GeometricTransformerEncoder(ft, 1, _block(2))(tokens.features)  # type: ignore[arg-type]


def _load_point_cloud_example():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "point_cloud_gta.py"
    spec = importlib.util.spec_from_file_location("point_cloud_gta", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@settings(max_examples=5)
@given(seed=gst.seeds(), g=global_elements(torch.float64))
def test_point_cloud_example_is_equivariant(seed, g):
    """The tutorial's model (examples/point_cloud_gta.py): apex moves with g, axis rotates."""
    ex = _load_point_cloud_example()
    torch.manual_seed(seed % 1000)
    model = ex.PointCloudGTA(FeatureType(8, 4, 4), num_layers=1, num_heads=2).double()
    gen = torch.Generator().manual_seed(seed)
    points, _, _ = ex.make_cones(2, 96, gen, moved=True, dtype=torch.float64)
    assert_equivariant(model, (points,), "points", ("points", "vectors"), g=g)
    # one training step runs and gives finite gradients
    loss = ex.loss_fn(model, *ex.make_cones(2, 96, gen, moved=False, dtype=torch.float64))
    loss.backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())
