"""Block-causal self-attention: query ``i`` sees exactly the keys of its block and the blocks before it.

The oracle is independent of the mask code: every query attends, without any causal mask, to the
key prefix it is allowed to see (a cross-attention call on truncated key tokens).
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import GeometricTokens
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig, GeometricTransformerDecoder, GTAttention
from geotok.nn import functional as GF
from geotok.testing import assert_equivariant
from geotok.testing import strategies as gst
from nn_strategies import feature_types, global_elements, token_sets

DTYPES = st.sampled_from([torch.float64, torch.float32])
MODES = st.sampled_from(["distance", "dot"])


def _module(m: torch.nn.Module, dtype: torch.dtype, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    for p in m.parameters():  # non-trivial biases, so that every channel matters
        torch.nn.init.normal_(p, std=0.5)
    return m.to(dtype)


@settings(max_examples=40, deadline=None)
@given(data=st.data(), dtype=DTYPES, mode=MODES, seed=gst.seeds())
def test_block_causal_equals_attention_to_the_visible_prefix(data, dtype, mode, seed):
    heads = data.draw(st.integers(1, 2))
    ft = data.draw(feature_types(heads))
    n = data.draw(st.integers(1, 7))
    block = data.draw(st.integers(1, 4))
    tokens = data.draw(token_sets(ft, (2,), n, dtype, mask=data.draw(st.booleans())))
    attn = _module(GTAttention(ft, num_heads=heads, point_similarity=mode), dtype, seed)
    out = attn(tokens, causal=True, causal_block=block).features
    tol = 1e-10 if dtype == torch.float64 else 2e-4
    for i in range(n):
        end = min((i // block + 1) * block, n)
        want = attn(tokens[:, i : i + 1], tokens[:, :end]).features[:, 0]
        assert torch.allclose(out[:, i], want, atol=tol, rtol=tol), (i, block, (out[:, i] - want).abs().max())


@settings(max_examples=20, deadline=None)
@given(data=st.data(), dtype=DTYPES, seed=gst.seeds())
def test_block_of_one_is_plain_causal_attention(data, dtype, seed):
    ft = data.draw(feature_types(2))
    tokens = data.draw(token_sets(ft, (2,), data.draw(st.integers(1, 6)), dtype, mask=data.draw(st.booleans())))
    attn = _module(GTAttention(ft, num_heads=2), dtype, seed)
    assert torch.equal(attn(tokens, causal=True).features, attn(tokens, causal=True, causal_block=1).features)


@settings(max_examples=30, deadline=None)
@given(data=st.data(), dtype=DTYPES, seed=gst.seeds())
def test_block_causal_attention_and_decoder_are_se3_equivariant(data, dtype, seed):
    heads = data.draw(st.integers(1, 2))
    ft = data.draw(feature_types(heads))
    n, m, block = data.draw(st.integers(2, 6)), data.draw(st.integers(1, 4)), data.draw(st.integers(2, 3))
    tokens = data.draw(token_sets(ft, (2,), n, dtype, mask=data.draw(st.booleans())))
    memory = data.draw(token_sets(ft, (2,), m, dtype))
    g = data.draw(global_elements(dtype))
    attn = _module(GTAttention(ft, num_heads=heads), dtype, seed)
    assert_equivariant(lambda t: attn(t, causal=True, causal_block=block), (tokens,), "tokens", "tokens", g=g)
    dec = _module(GeometricTransformerDecoder(ft, 1, config=BlockConfig(AttentionConfig(heads), FeedForwardConfig(8))), dtype, seed)
    assert_equivariant(lambda t, mem: dec(t, mem, causal_block=block), (tokens, memory), "tokens", "tokens", g=g)


def test_causal_visibility_pattern():
    pattern = GF.causal_visibility(6, 6, 2)
    expected = torch.tensor([[j // 2 <= i // 2 for j in range(6)] for i in range(6)])
    assert torch.equal(pattern, expected)
    assert torch.equal(GF.causal_visibility(4, 4, 1), torch.ones(4, 4, dtype=torch.bool).tril())
    # a trailing partial block (5 tokens, blocks of 2) sees itself and everything before
    assert GF.causal_visibility(5, 5, 2)[4].all()


def test_visible_rows_with_blocks():
    key_mask = torch.tensor([[False, False, True, False, False]])
    # block 2: queries 0, 1 see keys 0-1 (none valid); 2, 3 see 0-3; 4 sees 0-4
    assert GF.visible_rows(key_mask, True, 5, 2).tolist() == [[False, False, True, True, True]]
    assert GF.visible_rows(key_mask, True, 5, 1).tolist() == [[False, False, True, True, True]]
    key_mask = torch.tensor([[False, False, False, True, False]])
    assert GF.visible_rows(key_mask, True, 5, 2).tolist() == [[False, False, True, True, True]]


@pytest.mark.parametrize("bad", [0, -1, True, 1.5, "2"])
def test_bad_causal_block_is_refused_by_name(bad):
    ft = "4s+2v+2p"
    attn = GTAttention(ft, num_heads=2)
    tokens = GeometricTokens(torch.randn(1, 3, 16), SE3.random((1, 3)), ft)
    with pytest.raises(ValueError, match="causal_block"):
        attn(tokens, causal=True, causal_block=bad)
