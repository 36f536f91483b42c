"""The relative action decoder treats the arms alike: with the block-causal mask, permuting the arms
(their noisy actions, end-effector poses and learned arm embeddings) permutes the velocities.

With the plain token-causal mask (``self_attention="causal"``, the decoder before the block-causal
mask) arm 0 does not see arm 1's step ``k`` while arm 1 sees arm 0's, and the property fails: the
test shows that it can.
"""

from __future__ import annotations

import copy

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import GeometricTokens
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig
from geotok.testing.strategies import seeds

from raven.decoder import RelativeActionDecoder

FT = "8s+4v+4p"
BLOCK = BlockConfig(AttentionConfig(2), FeedForwardConfig(64))  # 2 heads, width 2 x 32


def _decoder(num_arms: int, mask: str, seed: int) -> RelativeActionDecoder:
    torch.manual_seed(seed)
    dec = RelativeActionDecoder(FT, num_arms=num_arms, horizon=4, num_blocks=2, block=BLOCK,
                                time_embedding_dim=8, self_attention=mask).double()
    with torch.no_grad():
        dec.arm_embedding.normal_(std=1.0)  # distinct arms
    return dec


def _inputs(num_arms: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(2, num_arms, 4, 10, generator=gen, dtype=torch.float64)
    t = torch.rand(2, generator=gen, dtype=torch.float64)
    pose = SE3.random((2, num_arms), generator=gen, translation_scale=1.0, dtype=torch.float64)
    scene = GeometricTokens(torch.randn(2, 5, 32, generator=gen, dtype=torch.float64),
                            SE3.random((2, 5), generator=gen, dtype=torch.float64), FT)
    return x, t, pose, scene


def _permuted(dec: RelativeActionDecoder, perm: list[int]) -> RelativeActionDecoder:
    other = copy.deepcopy(dec)
    with torch.no_grad():
        other.arm_embedding.copy_(dec.arm_embedding[perm])
    return other


@settings(max_examples=10, deadline=None)
@given(num_arms=st.integers(2, 3), seed=seeds(), data=st.data())
def test_block_causal_decoder_commutes_with_a_permutation_of_the_arms(num_arms, seed, data):
    perm = data.draw(st.permutations(list(range(num_arms))))
    dec = _decoder(num_arms, "block-causal", seed)
    x, t, pose, scene = _inputs(num_arms, seed)
    v = dec(x, t, pose, scene)
    v_perm = _permuted(dec, perm)(x[:, perm], t, pose[:, perm], scene)
    assert torch.allclose(v_perm, v[:, perm], atol=1e-10, rtol=1e-10)


def test_token_causal_decoder_does_not():
    dec = _decoder(2, "causal", 0)
    x, t, pose, scene = _inputs(2, 0)
    v = dec(x, t, pose, scene)
    v_perm = _permuted(dec, [1, 0])(x[:, [1, 0]], t, pose[:, [1, 0]], scene)
    assert not torch.allclose(v_perm, v[:, [1, 0]], atol=1e-6)


def test_one_arm_block_causal_equals_causal():
    x, t, pose, scene = _inputs(1, 3)
    block, causal = _decoder(1, "block-causal", 3), _decoder(1, "causal", 3)
    assert torch.equal(block(x, t, pose, scene), causal(x, t, pose, scene))


def test_step_k_sees_every_arm_at_step_k_but_not_later_steps():
    dec = _decoder(2, "block-causal", 1)
    x, t, pose, scene = _inputs(2, 1)
    v = dec(x, t, pose, scene)
    x2 = x.clone()
    x2[:, 1, 2:] += 1.0  # arm 1, steps 2 and 3
    v2 = dec(x2, t, pose, scene)
    assert torch.equal(v2[:, :, :2], v[:, :, :2])  # earlier steps of both arms untouched
    assert not torch.allclose(v2[:, 0, 2], v[:, 0, 2])  # arm 0 sees arm 1's step 2


def test_unknown_mask_is_refused():
    with pytest.raises(ValueError, match="self_attention"):
        RelativeActionDecoder(FT, num_arms=2, block=BLOCK, self_attention="diagonal")
