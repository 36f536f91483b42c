"""A key cache indexed over the batch equals attending to the indexed keys (several queries per memory)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig, GeometricTransformerDecoder, GTAttention
from geotok.testing import strategies as gst
from nn_strategies import feature_types, token_sets

DTYPES = st.sampled_from([torch.float64, torch.float32])


@settings(max_examples=25, deadline=None)
@given(data=st.data(), dtype=DTYPES, seed=gst.seeds())
def test_indexed_cache_equals_indexed_keys(data, dtype, seed):
    heads = data.draw(st.integers(1, 2))
    qt, kt = data.draw(feature_types(heads)), data.draw(feature_types(heads))
    b = data.draw(st.integers(1, 3))
    index = torch.tensor(data.draw(st.lists(st.integers(0, b - 1), min_size=1, max_size=6)))
    queries = data.draw(token_sets(qt, (len(index),), data.draw(st.integers(1, 4)), dtype, mask=data.draw(st.booleans())))
    keys = data.draw(token_sets(kt, (b,), data.draw(st.integers(1, 5)), dtype, mask=data.draw(st.booleans())))
    torch.manual_seed(seed)
    attn = GTAttention(qt, kt, heads).to(dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    want = attn(queries, keys[index]).features
    got = attn(queries, attn.precompute_keys(keys).index_batch(index)).features
    torch.testing.assert_close(got, want, atol=tol, rtol=tol)
    dec = GeometricTransformerDecoder(qt, 2, kt, BlockConfig(AttentionConfig(heads), FeedForwardConfig(8))).to(dtype)
    torch.testing.assert_close(dec(queries, dec.prepare_memory(keys).index_batch(index)).features,
                               dec(queries, keys[index]).features, atol=tol, rtol=tol)


def test_indexed_cache_passes_gradients_to_the_keys():
    ft = "4s+2v+2p"
    attn = GTAttention(ft, num_heads=2).double()
    from geotok import GeometricTokens
    from geotok.groups import SE3

    feats = torch.randn(2, 3, 16, dtype=torch.float64, requires_grad=True)
    keys = GeometricTokens(feats, SE3.random((2, 3), dtype=torch.float64), ft)
    queries = GeometricTokens(torch.randn(4, 2, 16, dtype=torch.float64), SE3.random((4, 2), dtype=torch.float64), ft)
    index = torch.tensor([0, 0, 1, 1])
    attn(queries, attn.precompute_keys(keys).index_batch(index)).features.sum().backward()
    grad_cached = feats.grad.clone()
    feats.grad = None
    attn(queries, keys[index]).features.sum().backward()
    torch.testing.assert_close(grad_cached, feats.grad)
    with pytest.raises(ValueError, match="index"):
        attn.precompute_keys(keys).index_batch(index[None])
