"""GTAttention and the GTA primitives: equivariance, agreement with independent oracles, errors."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import GTAttention
from geotok.nn import functional as GF
from geotok.testing import reference_attention as reference
from geotok.testing import assert_equivariant, check_equivariance
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens
from geotok.testing.strategies import feature_types, global_elements, token_sets

DTYPES = st.sampled_from([torch.float64, torch.float32])
MODES = st.sampled_from(["distance", "dot"])


def _module(m: torch.nn.Module, dtype: torch.dtype, seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    for p in m.parameters():  # non-trivial biases and gains, so that every channel matters
        torch.nn.init.normal_(p, std=0.5)
    return m.to(dtype).eval()


# ----------------------------------------------------------------------------------------------
# equivariance
# ----------------------------------------------------------------------------------------------


@settings(max_examples=60)
@given(data=st.data(), dtype=DTYPES, heads=st.integers(1, 3), n=st.integers(1, 5), seed=gst.seeds())
def test_self_attention_is_se3_equivariant(data, dtype, heads, n, seed):
    ft = data.draw(feature_types(heads))
    batch = data.draw(gst.batch_shapes(min_dims=0, max_dims=2, max_side=2))
    tokens = data.draw(token_sets(ft, batch, n, dtype))
    g = data.draw(global_elements(dtype))
    attn = _module(GTAttention(ft, num_heads=heads, point_similarity="distance"), dtype, seed)
    out = attn(tokens)
    assert out.feature_type == ft and out.features.dtype == dtype
    assert out.poses.rotation is tokens.poses.rotation
    # canonical outputs unchanged, poses carried along: tokens -> tokens
    assert_equivariant(attn, (tokens,), "tokens", "tokens", g=g)


@settings(max_examples=40)
@given(
    data=st.data(), dtype=DTYPES, heads=st.integers(1, 2), nq=st.integers(1, 4), nk=st.integers(1, 5), seed=gst.seeds()
)
def test_cross_attention_is_se3_equivariant(data, dtype, heads, nq, nk, seed):
    qt = data.draw(feature_types(heads))
    kt = data.draw(feature_types(heads))
    ot = data.draw(feature_types(1))
    head_type = data.draw(feature_types(1))
    batch = data.draw(gst.batch_shapes(min_dims=1, max_dims=2, max_side=2))
    queries = data.draw(token_sets(qt, batch, nq, dtype, mask=True))
    keys = data.draw(token_sets(kt, batch, nk, dtype, mask=True))
    g = data.draw(global_elements(dtype))
    attn = _module(GTAttention(qt, kt, heads, head_type=head_type, output_type=ot), dtype, seed)
    out = attn(queries, keys)
    assert out.feature_type == ot and out.features.shape == batch + (nq, ot.dim)
    assert torch.isfinite(out.features).all()
    assert_equivariant(lambda q, k: attn(q, k), (queries, keys), "tokens", "tokens", g=g)


@settings(max_examples=25)
@given(data=st.data(), dtype=DTYPES, seed=gst.seeds())
def test_irreps_channels_are_equivariant(data, dtype, seed):
    ft = FeatureType(2, 0, 2, ((1, 2), (2, 2), (3, 2)))
    tokens = data.draw(token_sets(ft, (2,), 4, dtype))
    g = data.draw(global_elements(dtype))
    attn = _module(GTAttention(ft, num_heads=2), dtype, seed)
    assert_equivariant(attn, (tokens,), "tokens", "tokens", g=g)


@settings(max_examples=30)
@given(data=st.data(), heads=st.integers(1, 2), seed=gst.seeds())
def test_dot_similarity_is_rotation_equivariant(data, heads, seed):
    ft = data.draw(feature_types(heads))
    tokens = data.draw(token_sets(ft, (2,), 4, torch.float64))
    rot = data.draw(gst.se3_elements(translation_kinds=("zero",)))  # rotations about the world origin
    attn = _module(GTAttention(ft, num_heads=heads, point_similarity="dot"), torch.float64, seed)
    assert_equivariant(attn, (tokens,), "tokens", "tokens", g=rot)


def test_dot_similarity_is_not_translation_invariant():
    torch.manual_seed(0)
    ft = FeatureType(4, 2, 4)
    dt = torch.float64
    tokens = GeometricTokens(torch.randn(2, 6, ft.dim, dtype=dt), SE3.random((2, 6), dtype=dt), ft)
    shift = SE3(torch.eye(3, dtype=dt), torch.tensor([3.0, -2.0, 1.0], dtype=dt))
    dot = _module(GTAttention(ft, num_heads=2, point_similarity="dot"), dt, 1)
    report = check_equivariance(dot, (tokens,), "tokens", "tokens", g=shift)
    assert not report.passed and report.max_abs_error > 1e-3, report
    # the same weights with the distance similarity: invariant under the same translation
    dist = GTAttention(ft, num_heads=2, point_similarity="distance").to(dt)
    dist.load_state_dict(dot.state_dict())
    assert_equivariant(dist, (tokens,), "tokens", "tokens", g=shift)


def test_scores_depend_on_relative_poses_only():
    """Point-only keys/queries: the attention weights equal softmax(-gamma |p_q - rel(p_k)|^2 / sqrt(d))."""
    torch.manual_seed(3)
    dt = torch.float64
    ht = FeatureType(2, 0, 2)  # 2 scalars carry one-hot values, 2 points carry the geometry
    nk, gamma = 3, 0.7
    pq = torch.randn(2, 3, dtype=dt)
    pk = torch.randn(nk, 2, 3, dtype=dt)
    q = torch.cat([torch.zeros(2, dtype=dt), pq.flatten()]).view(1, 1, 1, ht.dim)
    k = torch.cat([torch.zeros(nk, 2, dtype=dt), pk.flatten(1)], -1).view(1, nk, 1, ht.dim)
    v = torch.cat([torch.eye(nk, dtype=dt)[:, :2], torch.zeros(nk, 6, dtype=dt)], -1).view(1, nk, 1, ht.dim)
    gi = SE3.random((1, 1), dtype=dt, translation_scale=3.0)
    gj = SE3.random((1, nk), dtype=dt, translation_scale=3.0)
    out = reference.gta_attention(q, k, v, gi.rotation, gi.translation, gj.rotation, gj.translation, ht, distance_scale=gamma)
    rel = gj.relative_to(gi.expand(1, nk))[0]  # each key's frame expressed in the query's frame
    pk_in_q = torch.stack([rel[j].transform_points(pk[j]) for j in range(nk)])
    scores = -gamma * ((pq[None] - pk_in_q) ** 2).sum(dim=(-1, -2)) / math.sqrt(ht.dim)
    assert torch.allclose(out[0, 0, 0, :2], torch.softmax(scores, 0)[:2], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# agreement with independent implementations
# ----------------------------------------------------------------------------------------------


def _plain_mha(attn: GTAttention, x: torch.Tensor) -> torch.Tensor:
    """Multi-head attention written out: softmax(Q K^T / sqrt(d)) V with GTAttention's weights."""
    b, n, _ = x.shape
    h, d = attn.num_heads, attn.head_type.dim
    q = (x @ attn.q_proj.weight.T + attn.q_proj.bias).reshape(b, n, h, d).permute(0, 2, 1, 3)
    k = (x @ attn.k_proj.weight.T + attn.k_proj.bias).reshape(b, n, h, d).permute(0, 2, 1, 3)
    v = (x @ attn.v_proj.weight.T + attn.v_proj.bias).reshape(b, n, h, d).permute(0, 2, 1, 3)
    weights = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(d), dim=-1)
    o = (weights @ v).permute(0, 2, 1, 3).reshape(b, n, h * d)
    return o @ attn.out_proj.weight.T + attn.out_proj.bias


@settings(max_examples=30)
@given(data=st.data(), heads=st.integers(1, 3), n=st.integers(1, 6), mode=MODES, seed=gst.seeds())
def test_identity_poses_without_points_equal_plain_attention(data, heads, n, mode, seed):
    ft = data.draw(feature_types(heads, points=False))
    dt = torch.float64
    x = data.draw(gst.tensors((2, n, ft.dim)))
    tokens = GeometricTokens(x, SE3.identity((2, n), dtype=dt), ft)
    attn = _module(GTAttention(ft, num_heads=heads, point_similarity=mode), dt, seed)
    assert torch.allclose(attn(tokens).features, _plain_mha(attn, x), atol=1e-12, rtol=1e-10)


def _naive_gta(q, k, v, gq: SE3, gk: SE3, ht: FeatureType, mode: str, gamma: torch.Tensor, key_mask, causal):
    """Loop oracle from equation (3) of the paper, using FeatureType.apply for rho."""
    b, nq, h, d = q.shape
    nk = k.shape[1]
    pts = ht.point_slice
    dot = [i for i in range(d) if not (pts.start <= i < pts.stop)] if mode == "distance" else list(range(d))
    out = torch.zeros_like(q)
    for bi in range(b):
        for i in range(nq):
            gi = gq[bi, i]
            for hi in range(h):
                qi = ht.apply(gi, q[bi, i, hi])
                scores, values, allowed = [], [], []
                for j in range(nk):
                    gj = gk[bi, j]
                    kj = ht.apply(gj, k[bi, j, hi])
                    s = qi[dot] @ kj[dot]
                    if mode == "distance":
                        s = s - gamma[hi] * ((qi[pts] - kj[pts]) ** 2).sum()
                    scores.append(s / math.sqrt(d))
                    values.append(ht.apply(gj, v[bi, j, hi]))
                    allowed.append((key_mask is None or bool(key_mask[bi, j])) and (not causal or j <= i))
                if not any(allowed):
                    continue
                s = torch.stack(scores).masked_fill(~torch.tensor(allowed), float("-inf"))
                agg = (torch.softmax(s, 0)[:, None] * torch.stack(values)).sum(0)
                out[bi, i, hi] = ht.apply_inverse(gi, agg)
    return out


@settings(max_examples=20)
@given(data=st.data(), mode=MODES, causal=st.booleans(), masked=st.booleans())
def test_gta_attention_matches_loop_oracle(data, mode, causal, masked):
    ht = data.draw(feature_types(1))
    dt = torch.float64
    b, h = 2, 2
    nq = data.draw(st.integers(1, 4))
    nk = nq if causal else data.draw(st.integers(1, 4))
    q = data.draw(gst.tensors((b, nq, h, ht.dim)))
    k = data.draw(gst.tensors((b, nk, h, ht.dim)))
    v = data.draw(gst.tensors((b, nk, h, ht.dim)))
    gq = data.draw(gst.se3_elements(batch_shape=(b, nq), max_translation=5.0))
    gk = data.draw(gst.se3_elements(batch_shape=(b, nk), max_translation=5.0))
    if causal:
        gk = gq
    gamma = torch.tensor([0.3, 1.7], dtype=dt)
    key_mask = None
    if masked:
        key_mask = data.draw(gst.tensors((b, nk))) > 0
    got = reference.gta_attention(
        q, k, v, gq.rotation, gq.translation, gk.rotation, gk.translation, ht,
        point_similarity=mode, distance_scale=gamma, key_mask=key_mask, causal=causal,
    )  # fmt: skip
    want = _naive_gta(q, k, v, gq, gk, ht, mode, gamma, key_mask, causal)
    assert torch.allclose(got, want, atol=1e-10, rtol=1e-10)


@settings(max_examples=30)
@given(data=st.data(), mode=MODES, heads=st.integers(1, 3), masked=st.booleans(), seed=gst.seeds())
def test_fused_module_matches_primitive(data, mode, heads, masked, seed):
    """GTAttention's fused path == out_proj(gta_attention(q_proj, k_proj, v_proj))."""
    qt = data.draw(feature_types(heads))
    kt = data.draw(feature_types(heads))
    dt = torch.float64
    nq, nk = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 4))
    queries = data.draw(token_sets(qt, (2,), nq, dt, mask=masked))
    keys = data.draw(token_sets(kt, (2,), nk, dt, mask=masked))
    attn = _module(GTAttention(qt, kt, heads, point_similarity=mode), dt, seed)
    got = attn(queries, keys).features
    d = attn.head_type.dim
    q = attn.q_proj(queries.features).view(2, nq, heads, d)
    k = attn.k_proj(keys.features).view(2, nk, heads, d)
    v = attn.v_proj(keys.features).view(2, nk, heads, d)
    o = reference.gta_attention(
        q, k, v, queries.poses.rotation, queries.poses.translation, keys.poses.rotation, keys.poses.translation,
        attn.head_type, point_similarity=mode, distance_scale=attn.distance_scale, key_mask=keys.mask,
    )  # fmt: skip
    want = attn.out_proj(o.reshape(2, nq, heads * d))
    rows = torch.ones(2, nq, dtype=torch.bool)
    if masked:
        rows = queries.mask & keys.mask.any(-1, keepdim=True)
    want = torch.where(rows[..., None], want, torch.zeros((), dtype=dt))
    assert torch.allclose(got, want, atol=1e-11, rtol=1e-10)


@given(data=st.data())
def test_reference_folding_gives_the_distance_scores(data):
    """fold_query . fold_key = <q, k> off the points - gamma |P_q - P_k|^2 + gamma |P_q|^2 (constant over keys)."""
    ht = data.draw(gst.feature_types(max_multiplicity=2))
    q = data.draw(gst.tensors((3, 2, ht.dim)))  # (N, H, dh)
    k = data.draw(gst.tensors((3, 2, ht.dim)))
    gamma = torch.tensor([0.5, 2.0], dtype=torch.float64)
    got = (reference.fold_query(q, ht, distance_scale=gamma) * reference.fold_key(k, ht)).sum(-1)
    pts = ht.point_slice
    rest = [i for i in range(ht.dim) if not pts.start <= i < pts.stop]
    qp, kp = q[..., pts], k[..., pts]
    want = (q[..., rest] * k[..., rest]).sum(-1) - gamma * ((qp - kp) ** 2).sum(-1) + gamma * (qp**2).sum(-1)
    assert torch.allclose(got, want, atol=1e-12, rtol=1e-12)
    width = GF.folded_width(ht, "distance")
    assert reference.fold_query(q, ht).shape[-1] == reference.fold_key(k, ht).shape[-1] == width


# ----------------------------------------------------------------------------------------------
# parameters, gradients, errors
# ----------------------------------------------------------------------------------------------


def test_distance_scale_is_learnable_or_fixed():
    ft = FeatureType(2, 2, 2)
    tokens = GeometricTokens(torch.randn(1, 3, ft.dim), SE3.random((1, 3)), ft)
    learn = GTAttention(ft, num_heads=2, distance_scale=0.5)
    assert torch.allclose(learn.distance_scale, torch.full((2,), 0.5))
    learn(tokens).features.square().sum().backward()
    assert learn.log_distance_scale.grad is not None and torch.isfinite(learn.log_distance_scale.grad).all()
    assert learn.log_distance_scale.grad.abs().sum() > 0
    fixed = GTAttention(ft, num_heads=2, distance_scale=0.5, learn_distance_scale=False)
    assert "log_distance_scale" not in dict(fixed.named_parameters())
    assert "log_distance_scale" in dict(fixed.named_buffers())


def test_gradients_are_finite_at_identity_and_coincident_tokens():
    ft = FeatureType(2, 2, 2, ((2, 2),))
    x = torch.randn(1, 4, ft.dim, dtype=torch.float64, requires_grad=True)
    rot = torch.eye(3, dtype=torch.float64).expand(1, 4, 3, 3).clone().requires_grad_(True)
    trans = torch.zeros(1, 4, 3, dtype=torch.float64, requires_grad=True)
    attn = GTAttention(ft, num_heads=2).double()
    attn(GeometricTokens(x, SE3(rot, trans), ft)).features.sum().backward()
    for t in (x.grad, rot.grad, trans.grad):
        assert t is not None and torch.isfinite(t).all()


def test_invalid_arguments_raise_named_errors():
    ft = FeatureType(4, 2, 2)
    with pytest.raises(ValueError, match="num_heads"):
        GTAttention(ft, num_heads=0)
    with pytest.raises(ValueError, match="num_heads"):
        GTAttention(ft, num_heads=3)  # 4 scalars do not split into 3 heads
    with pytest.raises(ValueError, match="point_similarity"):
        GTAttention(ft, num_heads=2, point_similarity="cosine")
    with pytest.raises(ValueError, match="distance_scale"):
        GTAttention(ft, num_heads=2, distance_scale=0.0)
    with pytest.raises(ValueError, match="dropout"):
        GTAttention(ft, num_heads=2, dropout=1.5)
    with pytest.raises(TypeError, match="query_type"):
        GTAttention(42, num_heads=2)  # type: ignore[arg-type]
    attn = GTAttention(ft, num_heads=2)
    tokens = GeometricTokens(torch.randn(2, 3, ft.dim), SE3.random((2, 3)), ft)
    with pytest.raises(TypeError, match="queries"):
        attn(tokens.features)  # type: ignore[arg-type]
    other = GeometricTokens(torch.randn(2, 3, 6), SE3.random((2, 3)), FeatureType(6))
    with pytest.raises(ValueError, match="queries"):
        attn(other)
    with pytest.raises(ValueError, match="keys"):
        attn(tokens, GeometricTokens(torch.randn(3, 3, ft.dim), SE3.random((3, 3)), ft))
    with pytest.raises(ValueError, match="causal"):
        attn(tokens, GeometricTokens(torch.randn(2, 5, ft.dim), SE3.random((2, 5)), ft), causal=True)
    cross = GTAttention(ft, FeatureType(6), num_heads=2)
    with pytest.raises(ValueError, match="keys"):
        cross(tokens)  # self-attention needs key_type == query_type
    with pytest.raises(ValueError, match="point_similarity"):
        reference.gta_attention(
            torch.zeros(1, 1, 1, 3), torch.zeros(1, 1, 1, 3), torch.zeros(1, 1, 1, 3), torch.eye(3)[None, None],
            torch.zeros(1, 1, 3), torch.eye(3)[None, None], torch.zeros(1, 1, 3), FeatureType(0, 1),
            point_similarity="x",
        )  # fmt: skip


def test_string_feature_types_and_repr():
    attn = GTAttention("8s+4v+4p", num_heads=4, output_type="2s")
    assert attn.head_type == FeatureType(2, 1, 1)
    assert attn.out_proj.out_features == 2
    assert "point_similarity='distance'" in repr(attn)
