"""An empty key set (Nk = 0) gives zeros, never NaN, in every attention path (issue 18, case 8)."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3
from geotok.nn import GTAttention
from geotok.nn import functional as GF
from geotok.testing import reference_attention as reference
from geotok.tokens import GeometricTokens
from nn_strategies import feature_types, token_sets

DTYPES = st.sampled_from([torch.float64, torch.float32])
MODES = st.sampled_from(["distance", "dot"])


@settings(max_examples=20, deadline=None)
@given(data=st.data(), dtype=DTYPES, mode=MODES)
def test_cross_attention_to_no_keys_is_zero_with_finite_gradients(data, dtype, mode):
    heads = data.draw(st.integers(1, 2))
    qt = data.draw(feature_types(heads))
    queries = data.draw(token_sets(qt, (2,), data.draw(st.integers(1, 3)), dtype))
    queries = queries.with_features(queries.features.clone().requires_grad_(True))
    keys = GeometricTokens(torch.zeros(2, 0, qt.dim, dtype=dtype), SE3.identity((2, 0), dtype=dtype), qt)
    torch.manual_seed(0)
    attn = GTAttention(qt, qt, heads, point_similarity=mode).to(dtype)
    out = attn(queries, keys).features
    assert torch.equal(out, torch.zeros_like(out))  # the docs promise zeros (out bias not added either)
    out.sum().backward()
    assert torch.isfinite(queries.features.grad).all()
    # the precomputed key cache path
    cached = attn(queries, attn.precompute_keys(keys)).features
    assert torch.equal(cached, torch.zeros_like(cached))

@given(dtype=DTYPES, mode=MODES)
def test_raw_gta_attention_with_no_keys_is_zero(dtype, mode):
    from geotok.features import FeatureType

    ht = FeatureType(2, 1, 1)
    q = torch.randn(2, 3, 2, ht.dim, dtype=dtype)
    k = torch.zeros(2, 0, 2, ht.dim, dtype=dtype)
    pq = SE3.random((2, 3), dtype=dtype, translation_scale=100.0)
    pk = SE3.identity((2, 0), dtype=dtype)
    out = reference.gta_attention(q, k, k, pq.rotation, pq.translation, pk.rotation, pk.translation, ht, point_similarity=mode)
    assert out.shape == q.shape and torch.equal(out, torch.zeros_like(out))


def test_masked_mean_translation_of_no_token_is_zero():
    t = torch.zeros(4, 0, 3, dtype=torch.float64)
    assert torch.equal(GF.masked_mean_translation(t, None), torch.zeros(4, 3, dtype=torch.float64))
    assert torch.equal(GF.masked_mean_translation(t, torch.zeros(4, 0, dtype=torch.bool)), torch.zeros(4, 3, dtype=torch.float64))
