"""Token-wise layers, pooling and the time embedding: equivariance and behaviour."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import GeometricFeedForward, GeometricLayerNorm, GlobalPool, SinusoidalTimeEmbedding
from geotok.testing import assert_equivariant
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens
from geotok.testing.strategies import feature_types, global_elements, token_sets

DTYPES = st.sampled_from([torch.float64, torch.float32])


def _init(m: torch.nn.Module, dtype: torch.dtype, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    for p in m.parameters():
        torch.nn.init.normal_(p, mean=0.5, std=0.5)
    return m.to(dtype)


# ----------------------------------------------------------------------------------------------
# GeometricFeedForward
# ----------------------------------------------------------------------------------------------


@settings(max_examples=50)
@given(data=st.data(), dtype=DTYPES, n=st.integers(1, 4), seed=gst.seeds())
def test_feedforward_is_equivariant(data, dtype, n, seed):
    ft = data.draw(feature_types(1))
    out_t = data.draw(feature_types(1))
    batch = data.draw(gst.batch_shapes(min_dims=0, max_dims=2, max_side=2))
    tokens = data.draw(token_sets(ft, batch, n, dtype, mask=True))
    g = data.draw(global_elements(dtype))
    ffn = _init(GeometricFeedForward(ft, 8, output_type=out_t), dtype, seed)
    out = ffn(tokens)
    assert out.feature_type == out_t and out.mask is tokens.mask and out.poses is tokens.poses
    assert_equivariant(ffn, (tokens,), "tokens", "tokens", g=g)


def test_feedforward_on_tensors_and_errors():
    ft = FeatureType(2, 1, 1)
    ffn = GeometricFeedForward(ft, activation="silu")
    assert ffn.hidden_dim == 4 * ft.dim
    x = torch.randn(5, ft.dim)
    assert ffn(x).shape == (5, ft.dim)
    tokens = GeometricTokens(x[None], SE3.random((1, 5)), ft)
    assert torch.equal(ffn(tokens).features[0], ffn(x))
    with pytest.raises(ValueError, match="activation"):
        GeometricFeedForward(ft, activation="tanh-ish")
    with pytest.raises(ValueError, match="hidden_dim"):
        GeometricFeedForward(ft, 0)
    with pytest.raises(ValueError, match="x"):
        ffn(torch.randn(5, 3))
    with pytest.raises(TypeError, match="x"):
        ffn([1.0, 2.0])  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# GeometricLayerNorm
# ----------------------------------------------------------------------------------------------


@settings(max_examples=50)
@given(data=st.data(), dtype=DTYPES, n=st.integers(1, 4), seed=gst.seeds())
def test_layer_norm_is_equivariant(data, dtype, n, seed):
    ft = data.draw(feature_types(1))
    tokens = data.draw(token_sets(ft, (2,), n, dtype))
    g = data.draw(global_elements(dtype))
    norm = _init(GeometricLayerNorm(ft), dtype, seed)
    assert_equivariant(norm, (tokens,), "tokens", "tokens", g=g)


@given(x=gst.tensors((3, 5, FeatureType(4, 3, 2, ((2, 2),)).dim), scale=10.0))
def test_layer_norm_normalizes_each_kind(x):
    ft = FeatureType(4, 3, 2, ((2, 2),))
    y = GeometricLayerNorm(ft, eps=1e-12).double()(x)
    parts = ft.split(y)
    assert torch.allclose(parts.scalars.mean(-1), torch.zeros(3, 5, dtype=x.dtype), atol=1e-9)
    assert torch.allclose(parts.scalars.var(-1, unbiased=False), torch.ones(3, 5, dtype=x.dtype), atol=1e-8)
    for block in (parts.vectors, parts.points, parts.irreps[2]):
        rms = block.square().sum(-1).mean(-1).sqrt()  # RMS of the channel norms
        assert torch.allclose(rms, torch.ones_like(rms), atol=1e-8)
    # a vector channel stays a multiple of itself: directions are kept
    xv = ft.split(x).vectors
    cos = torch.nn.functional.cosine_similarity(parts.vectors, xv, dim=-1)
    assert torch.allclose(cos, torch.ones_like(cos), atol=1e-9)


def _layer_norm_oracle(norm: GeometricLayerNorm, x: torch.Tensor) -> torch.Tensor:
    """The definition, channel group by channel group (the layer computes all groups in one pass)."""
    ft = norm.feature_type
    parts = ft.split(x)
    out = []
    if ft.scalars:
        out.append(torch.nn.functional.layer_norm(parts.scalars, (ft.scalars,), norm.scalar_weight, norm.scalar_bias,
                                                  norm.eps))
    blocks = [b for b in (parts.vectors, parts.points) if b.shape[-2]] + [parts.irreps[l] for l, _ in ft.irreps]
    for gain, block in zip(norm.gains, blocks):  # (..., m, 2l+1)
        rms = torch.sqrt(block.square().sum(-1).mean(-1) + norm.eps)[..., None, None]
        out.append((block / rms * gain[:, None]).flatten(-2))
    return torch.cat(out, -1)


@settings(max_examples=30)
@given(data=st.data(), seed=gst.seeds())
def test_layer_norm_matches_the_per_group_definition(data, seed):
    ft = data.draw(feature_types(1))
    x = data.draw(gst.tensors((2, 3, ft.dim), scale=10.0))
    norm = _init(GeometricLayerNorm(ft), torch.float64, seed)
    torch.testing.assert_close(norm(x), _layer_norm_oracle(norm, x), atol=1e-12, rtol=1e-12)
    norm32 = _init(GeometricLayerNorm(ft), torch.float32, seed)
    torch.testing.assert_close(norm32(x.float()), _layer_norm_oracle(norm32, x.float()), atol=1e-5, rtol=1e-5)


def test_layer_norm_of_zeros_has_finite_gradients():
    ft = FeatureType(2, 2, 2)
    x = torch.zeros(4, ft.dim, requires_grad=True)
    norm = GeometricLayerNorm(ft)
    y = norm(x)
    assert torch.isfinite(y).all()
    y.sum().backward()
    assert torch.isfinite(x.grad).all()
    assert GeometricLayerNorm(ft, elementwise_affine=False)(x).shape == x.shape
    with pytest.raises(ValueError, match="eps"):
        GeometricLayerNorm(ft, eps=0.0)
    with pytest.raises(ValueError, match="x"):
        norm(torch.zeros(4, 3))


# ----------------------------------------------------------------------------------------------
# GlobalPool
# ----------------------------------------------------------------------------------------------


@settings(max_examples=60)
@given(data=st.data(), dtype=DTYPES, n=st.integers(1, 5), masked=st.booleans())
def test_global_pool_output_transforms_with_g(data, dtype, n, masked):
    ft = data.draw(feature_types(1))
    batch = data.draw(gst.batch_shapes(min_dims=0, max_dims=2, max_side=3))
    tokens = data.draw(token_sets(ft, batch, n, dtype, mask=masked))
    if masked:  # an empty set pools to zeros, which is no point of the world: keep one token valid
        mask = tokens.mask.clone()
        mask[..., 0] = True
        tokens = tokens.with_mask(mask)
    g = data.draw(global_elements(dtype))
    pool = GlobalPool(ft)
    out = pool(tokens)
    assert out.shape == batch + (ft.dim,)
    # scalars invariant, vectors rotate, points rotate and translate, irreps by Wigner-D
    assert_equivariant(pool, (tokens,), "tokens", ft, g=g)


def test_global_pool_is_the_masked_mean_of_global_features():
    torch.manual_seed(0)
    ft = FeatureType(1, 1, 1)
    dt = torch.float64
    poses = SE3.random((2, 4), dtype=dt, translation_scale=2.0)
    mask = torch.tensor([[True, False, True, True], [False, False, False, False]])
    tokens = GeometricTokens(torch.randn(2, 4, ft.dim, dtype=dt), poses, ft, mask)
    out = GlobalPool(ft)(tokens)
    glob = tokens.to_global()
    assert torch.allclose(out[0], glob[0, [0, 2, 3]].mean(0))
    assert torch.equal(out[1], torch.zeros(ft.dim, dtype=dt))  # nothing valid: zeros, finite
    parts = GlobalPool(ft, return_parts=True)(tokens)
    assert parts.points.shape == (2, 1, 3)
    # a point feature at each token's origin pools to the mean of the valid origins
    at_origin = GeometricTokens(torch.zeros(2, 4, ft.dim, dtype=dt), poses, ft, mask)
    pooled = GlobalPool(ft, return_parts=True)(at_origin).points[0, 0]
    assert torch.allclose(pooled, poses.translation[0, [0, 2, 3]].mean(0))
    with pytest.raises(TypeError, match="tokens"):
        GlobalPool(ft)(glob)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# SinusoidalTimeEmbedding
# ----------------------------------------------------------------------------------------------


@given(t=gst.tensors((4, 3)), dim=st.sampled_from([2, 4, 16, 64]), scale=st.floats(0.5, 100.0))
def test_time_embedding_formula(t, dim, scale):
    emb = SinusoidalTimeEmbedding(dim, scale=scale)
    e = emb(t)
    assert e.shape == (4, 3, dim) and e.dtype == t.dtype
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float64) / max(half - 1, 1))
    arg = scale * t[..., None] * freqs
    assert torch.allclose(e, torch.cat([arg.sin(), arg.cos()], -1), atol=1e-12)
    # the scale multiplies the time before embedding
    assert torch.allclose(e, SinusoidalTimeEmbedding(dim, scale=1.0)(t * scale), atol=1e-9)


def test_time_embedding_defaults_and_errors():
    emb = SinusoidalTimeEmbedding(8)
    assert emb.scale == 20.0
    e0 = emb(0.0)
    assert torch.equal(e0, torch.cat([torch.zeros(4), torch.ones(4)]))
    assert emb(torch.tensor([0, 1])).dtype == torch.float32
    assert not list(emb.parameters())
    with pytest.raises(ValueError, match="dim"):
        SinusoidalTimeEmbedding(7)
    with pytest.raises(ValueError, match="scale"):
        SinusoidalTimeEmbedding(8, scale=0.0)
