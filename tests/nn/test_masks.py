"""Masks: padded tokens never influence valid outputs, causality holds, empty rows stay finite."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig
from geotok.nn import GeometricTransformerDecoder, GeometricTransformerEncoder, GlobalPool, GTAttention
from geotok.nn import functional as GF
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens
from geotok.testing.strategies import feature_types, token_sets
from nn_strategies import perturb_masked

DTYPES = st.sampled_from([torch.float64, torch.float32])
MODES = st.sampled_from(["distance", "dot"])


def _valid_close(a: GeometricTokens, b: GeometricTokens, mask: torch.Tensor | None, tol: float) -> None:
    fa, fb = a.features, b.features
    if mask is not None:
        fa, fb = fa[mask], fb[mask]
    assert torch.isfinite(fa).all() and torch.isfinite(fb).all()
    assert torch.allclose(fa, fb, atol=tol, rtol=tol), (fa - fb).abs().max()


@settings(max_examples=40)
@given(data=st.data(), dtype=DTYPES, mode=MODES, nan=st.booleans(), seed=gst.seeds())
def test_masked_keys_do_not_influence_attention(data, dtype, mode, nan, seed):
    heads = data.draw(st.integers(1, 2))
    qt, kt = data.draw(feature_types(heads)), data.draw(feature_types(heads))
    n, m = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 6))
    queries = data.draw(token_sets(qt, (2,), n, dtype, mask=True))
    keys = data.draw(token_sets(kt, (2,), m, dtype, mask=True))
    torch.manual_seed(seed)
    cross = GTAttention(qt, kt, heads, point_similarity=mode).to(dtype)
    selfa = GTAttention(qt, num_heads=heads, point_similarity=mode).to(dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    _valid_close(cross(queries, keys), cross(queries, perturb_masked(keys, seed, nan=nan)), queries.mask, tol)
    _valid_close(selfa(queries), selfa(perturb_masked(queries, seed, nan=nan)), queries.mask, tol)
    # outputs of masked queries are zero
    masked_out = cross(queries, keys).features[~queries.mask]
    assert torch.equal(masked_out, torch.zeros_like(masked_out))


@settings(max_examples=15)
@given(data=st.data(), dtype=DTYPES, seed=gst.seeds())
def test_masked_tokens_do_not_influence_stacks_and_pooling(data, dtype, seed):
    ft = data.draw(feature_types(2))
    at = data.draw(feature_types(2))
    obs = data.draw(token_sets(ft, (2,), 5, dtype, mask=True))
    act = data.draw(token_sets(at, (2,), 3, dtype, mask=True))
    torch.manual_seed(seed)
    block = BlockConfig(AttentionConfig(2), FeedForwardConfig(16))
    enc = GeometricTransformerEncoder(ft, 2, block).to(dtype)
    dec = GeometricTransformerDecoder(at, 2, ft, block).to(dtype)
    tol = 1e-11 if dtype == torch.float64 else 1e-4
    obs2, act2 = perturb_masked(obs, seed), perturb_masked(act, seed + 1)
    mem, mem2 = enc(obs), enc(obs2)
    _valid_close(mem, mem2, obs.mask, tol)
    _valid_close(dec(act, mem), dec(act2, mem2), act.mask, tol)
    pool = GlobalPool(ft)
    assert torch.allclose(pool(mem), pool(mem2), atol=tol, rtol=tol)


@settings(max_examples=30)
@given(data=st.data(), dtype=DTYPES, mode=MODES, seed=gst.seeds())
def test_causal_self_attention_ignores_later_tokens(data, dtype, mode, seed):
    heads = data.draw(st.integers(1, 2))
    ft = data.draw(feature_types(heads))
    n = data.draw(st.integers(2, 6))
    t = data.draw(st.integers(1, n - 1))
    tokens = data.draw(token_sets(ft, (2,), n, dtype, mask=data.draw(st.booleans())))
    changed_f = tokens.features.clone()
    changed_f[:, t:] = data.draw(gst.tensors(changed_f[:, t:].shape, dtype=dtype, scale=10.0))
    other = SE3.random((2, n), generator=torch.Generator().manual_seed(seed), translation_scale=10.0, dtype=dtype)
    rot = torch.cat([tokens.poses.rotation[:, :t], other.rotation[:, t:]], 1)
    trans = torch.cat([tokens.poses.translation[:, :t], other.translation[:, t:]], 1)
    changed = GeometricTokens(changed_f, SE3(rot, trans), ft, tokens.mask)
    torch.manual_seed(seed)
    for module in (
        GTAttention(ft, num_heads=heads, point_similarity=mode).to(dtype),
        GeometricTransformerDecoder(
            ft, 1, FeatureType(2), BlockConfig(AttentionConfig(heads, point_similarity=mode), FeedForwardConfig(8))
        ).to(dtype),
    ):
        if isinstance(module, GTAttention):
            a, b = module(tokens, causal=True), module(changed, causal=True)
        else:
            memory = GeometricTokens(torch.randn(2, 3, 2, dtype=dtype), SE3.random((2, 3), dtype=dtype), FeatureType(2))
            a, b = module(tokens, memory), module(changed, memory)
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        assert torch.allclose(a.features[:, :t], b.features[:, :t], atol=tol, rtol=tol)
    # not vacuous: without the causal mask, earlier outputs do depend on later tokens
    attn = GTAttention(ft, num_heads=heads, point_similarity=mode).to(dtype)
    if tokens.mask is None or bool(tokens.mask[:, t:].any()):
        assert not torch.allclose(attn(tokens).features[:, :t], attn(changed).features[:, :t])


@given(dtype=DTYPES, causal=st.booleans(), mode=MODES)
def test_fully_masked_rows_are_finite_zeros_with_finite_gradients(dtype, causal, mode):
    ft = FeatureType(2, 2, 2, ((1, 2),))
    torch.manual_seed(0)
    x = torch.randn(2, 4, ft.dim, dtype=dtype, requires_grad=True)
    mask = torch.tensor([[False, False, False, False], [False, False, True, True]])  # row 0: nothing valid
    tokens = GeometricTokens(x, SE3.random((2, 4), dtype=dtype), ft, mask)
    attn = GTAttention(ft, num_heads=2, point_similarity=mode, dropout=0.2).to(dtype).train()
    out = attn(tokens, causal=causal).features
    assert torch.isfinite(out).all()
    assert torch.equal(out[0], torch.zeros_like(out[0]))
    assert torch.equal(out[1, :2], torch.zeros_like(out[1, :2]))  # masked queries (and, causal, nothing visible)
    # cross-attention from valid queries to an empty key set
    queries = GeometricTokens(x, tokens.poses, ft)
    empty = attn(queries, tokens.with_mask(torch.zeros(2, 4, dtype=torch.bool))).features
    assert torch.equal(empty, torch.zeros_like(empty))
    (out.sum() + empty.sum() + attn(queries, tokens).features.sum()).backward()
    assert torch.isfinite(x.grad).all()
    for p in attn.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()


def test_attention_mask_helper_shapes():
    km = torch.tensor([[True, False, True], [False, False, False]])
    mask, is_causal = GF.attention_mask(km, False, 2, 3)
    assert mask.shape == (2, 1, 1, 3) and not is_causal
    assert mask[1].all()  # an empty row is opened (and zeroed by the caller)
    mask, is_causal = GF.attention_mask(km, True, 3, 3)
    assert mask.shape == (2, 1, 3, 3) and not is_causal
    assert mask[0, 0].tolist() == [[True, False, False], [True, False, False], [True, False, True]]
    assert GF.attention_mask(None, True, 3, 3) == (None, True)
    rows = GF.visible_rows(km, True, 3)
    assert rows.tolist() == [[True, True, True], [False, False, False]]
