"""Cached cross-attention keys (GTAttention.precompute_keys, decoder prepare_memory) and masked queries."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig
from geotok.nn import DecoderMemoryCache, GeometricTransformerDecoder, GTAKeyCache, GTAttention
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens
from geotok.testing.strategies import feature_types, token_sets
from nn_strategies import perturb_masked, random_init

DTYPES = st.sampled_from([torch.float64, torch.float32])
MODES = st.sampled_from(["distance", "dot"])


@settings(max_examples=30)
@given(data=st.data(), dtype=DTYPES, mode=MODES, masked=st.booleans(), seed=gst.seeds())
def test_cached_keys_give_the_same_attention_and_gradients(data, dtype, mode, masked, seed):
    heads = data.draw(st.integers(1, 2))
    qt, kt = data.draw(feature_types(heads)), data.draw(feature_types(heads))
    nq, nk = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 5))
    batch = data.draw(gst.batch_shapes(min_dims=1, max_dims=2, max_side=2))
    queries = data.draw(token_sets(qt, batch, nq, dtype, mask=masked))
    keys = data.draw(token_sets(kt, batch, nk, dtype, mask=masked))
    causal = nq == nk and data.draw(st.booleans())
    attn = random_init(GTAttention(qt, kt, heads, point_similarity=mode), dtype, seed)
    want = attn(queries, keys, causal=causal).features
    cache = attn.precompute_keys(keys)
    assert isinstance(cache, GTAKeyCache) and cache.num_tokens == nk
    for _ in range(2):  # reusable
        assert torch.equal(attn(queries, cache, causal=causal).features, want)
    # gradients through a cache used twice == through the raw keys used twice
    attn.zero_grad(set_to_none=True)
    (attn(queries, keys).features.square().sum() + attn(queries, keys).features.sum()).backward()
    grads = {n: p.grad for n, p in attn.named_parameters()}
    attn.zero_grad(set_to_none=True)
    cache = attn.precompute_keys(keys)
    (attn(queries, cache).features.square().sum() + attn(queries, cache).features.sum()).backward()
    for n, p in attn.named_parameters():
        if grads[n] is None:  # e.g. the distance scale without point channels
            assert p.grad is None, n
            continue
        assert torch.allclose(p.grad, grads[n], atol=1e-10 if dtype == torch.float64 else 1e-4, rtol=1e-6), n


@settings(max_examples=15)
@given(data=st.data(), dtype=DTYPES, mode=MODES, seed=gst.seeds())
def test_decoder_prepared_memory_equals_raw_memory(data, dtype, mode, seed):
    ft, mt = data.draw(feature_types(2)), data.draw(feature_types(2))
    tokens = data.draw(token_sets(ft, (2,), 4, dtype, mask=data.draw(st.booleans())))
    memory = data.draw(token_sets(mt, (2,), 5, dtype, mask=True))
    block = BlockConfig(AttentionConfig(2, point_similarity=mode), FeedForwardConfig(16))
    dec = random_init(GeometricTransformerDecoder(ft, 2, mt, block), dtype, seed)
    cache = dec.prepare_memory(memory)
    assert isinstance(cache, DecoderMemoryCache) and len(cache.layers) == 2
    want = dec(tokens, memory).features
    assert torch.equal(dec(tokens, cache).features, want)
    assert torch.equal(dec(tokens, cache, causal=False).features, dec(tokens, memory, causal=False).features)
    # one layer on its own accepts its own cache
    layer = dec.layers[0]
    assert torch.equal(layer(tokens, layer.prepare_memory(memory)).features, layer(tokens, memory).features)


def test_stale_or_foreign_caches_are_rejected():
    torch.manual_seed(0)
    ft, mt = FeatureType(4, 2, 2), FeatureType(2, 2, 2)
    q = GeometricTokens(torch.randn(2, 3, ft.dim), SE3.random((2, 3)), ft)
    m = GeometricTokens(torch.randn(2, 5, mt.dim), SE3.random((2, 5)), mt)
    attn, other = GTAttention(ft, mt, 2), GTAttention(ft, mt, 2)
    cache = attn.precompute_keys(m)
    with pytest.raises(ValueError, match="another"):
        other(q, cache)
    with pytest.raises(ValueError, match="batch shape"):
        attn(q[:1], cache)
    with pytest.raises(ValueError, match="causal"):
        attn(q, cache, causal=True)
    with pytest.raises(ValueError, match="keys"):
        attn.precompute_keys(q)  # wrong feature type
    opt = torch.optim.SGD(attn.parameters(), lr=0.1)
    attn(q, cache).features.sum().backward()
    opt.step()
    with pytest.raises(ValueError, match="stale"):
        attn(q, cache)
    attn(q, attn.precompute_keys(m))  # a fresh cache works
    block = BlockConfig(AttentionConfig(2))
    dec, dec2 = GeometricTransformerDecoder(ft, 1, mt, block), GeometricTransformerDecoder(ft, 1, mt, block)
    with pytest.raises(ValueError, match="another decoder"):
        dec2(q, dec.prepare_memory(m))
    with pytest.raises(ValueError, match="memory"):
        dec.prepare_memory(q)


@settings(max_examples=20)
@given(data=st.data(), dtype=DTYPES, mode=MODES, seed=gst.seeds())
def test_garbage_in_masked_queries_leaves_outputs_and_gradients_finite(data, dtype, mode, seed):
    """Cross-attention: masked queries may hold NaN features and wild poses (padding)."""
    heads = data.draw(st.integers(1, 2))
    qt, kt = data.draw(feature_types(heads)), data.draw(feature_types(heads))
    queries = data.draw(token_sets(qt, (2,), 4, dtype, mask=True))
    keys = data.draw(token_sets(kt, (2,), 3, dtype))
    attn = random_init(GTAttention(qt, kt, heads, point_similarity=mode), dtype, seed).train()
    bad = perturb_masked(queries, seed, nan=True)
    feats = bad.features.clone().requires_grad_(True)
    out = attn(bad.with_features(feats), keys).features
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    assert torch.allclose(out[queries.mask], attn(queries, keys).features[queries.mask], atol=tol, rtol=tol)
    assert torch.equal(out[~queries.mask], torch.zeros_like(out[~queries.mask]))
    out.square().sum().backward()
    assert torch.isfinite(feats.grad).all()
    for p in attn.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()


def test_attention_dropout_is_active_in_training_only():
    torch.manual_seed(0)
    ft = FeatureType(4, 2, 2)
    tokens = GeometricTokens(torch.randn(2, 6, ft.dim), SE3.random((2, 6)), ft)
    memory = GeometricTokens(torch.randn(2, 5, ft.dim), SE3.random((2, 5)), ft)
    attn = GTAttention(ft, num_heads=2, dropout=0.5).train()
    cache = attn.precompute_keys(memory)
    for run in (lambda: attn(tokens), lambda: attn(tokens, memory), lambda: attn(tokens, cache)):
        assert not torch.allclose(run().features, run().features)
    attn.eval()
    for run in (lambda: attn(tokens), lambda: attn(tokens, cache)):
        assert torch.equal(run().features, run().features)
