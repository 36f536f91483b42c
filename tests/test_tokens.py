"""GeometricTokens: frames (to_global / from_global), the global action, cat, indexing, moves, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import FeatureType, GeometricTokens
from geotok.groups import SE3
from geotok.testing import assert_equivariant, by_representation
from geotok.testing import strategies as gst
from geotok.testing.tolerances import default_tolerance


@st.composite
def feature_types(draw) -> FeatureType:
    degrees = draw(st.lists(st.integers(1, 3), unique=True, max_size=2))
    ft = FeatureType(draw(st.integers(0, 4)), draw(st.integers(0, 4)), draw(st.integers(0, 4)),
                     tuple((l, draw(st.integers(1, 2))) for l in degrees))  # fmt: skip
    return ft if not ft.is_empty else FeatureType(1, 1, 1)


@st.composite
def token_sets(draw, dtype=torch.float64, batch_shape=None, with_mask=None, max_translation=1e3):
    """Random GeometricTokens: feature type, batch shape, token count, poses (hard rotations, large t), mask."""
    ft = draw(feature_types())
    batch = draw(gst.batch_shapes(max_dims=2, max_side=3)) if batch_shape is None else tuple(batch_shape)
    n = draw(st.integers(1, 5))
    dt = draw(dtype) if isinstance(dtype, st.SearchStrategy) else dtype
    poses = draw(gst.se3_elements(dtype=dt, batch_shape=batch + (n,), max_translation=max_translation))
    features = draw(gst.tensors(batch + (n, ft.dim), dtype=dt))
    use_mask = draw(st.booleans()) if with_mask is None else with_mask
    mask = None
    if use_mask:
        gen = torch.Generator().manual_seed(draw(gst.seeds()))
        mask = torch.rand(batch + (n,), generator=gen) < 0.7
    return GeometricTokens(features, poses, ft, mask)


def _bound(tokens: GeometricTokens, dtype: torch.dtype | None = None) -> float:
    scale = 1.0 + float(tokens.features.abs().max()) + math.sqrt(3) * float(tokens.poses.translation.abs().max())
    return default_tolerance(dtype or tokens.dtype).bound(scale)


def _max_err(a: torch.Tensor, b: torch.Tensor) -> float:
    assert a.shape == b.shape, (a.shape, b.shape)
    return float((a.double() - b.double()).abs().max()) if a.numel() else 0.0


# ----------------------------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------------------------


@given(token_sets(dtype=gst.dtypes()))
def test_to_global_from_global_round_trip(tokens):
    f = tokens.to_global()
    assert f.shape == tokens.features.shape and f.dtype == tokens.dtype
    back = GeometricTokens.from_global(f, tokens.poses, tokens.feature_type, tokens.mask)
    assert _max_err(back.features, tokens.features) <= _bound(tokens)
    assert back.mask is tokens.mask and back.poses is tokens.poses
    # the other way round: global features -> tokens -> global features
    again = GeometricTokens.from_global(tokens.features, tokens.poses, tokens.feature_type).to_global()
    assert _max_err(again, tokens.features) <= _bound(tokens)


@given(token_sets())
def test_to_global_is_rho_of_pose_per_token(tokens):
    ft, P = tokens.feature_type, tokens.poses
    z = tokens.split()
    f = ft.split(tokens.to_global())
    R, t = P.rotation, P.translation
    b = _bound(tokens)
    assert _max_err(f.scalars, z.scalars) == 0.0
    assert _max_err(f.vectors, (R.unsqueeze(-3) @ z.vectors.unsqueeze(-1)).squeeze(-1)) <= b
    assert _max_err(f.points, (R.unsqueeze(-3) @ z.points.unsqueeze(-1)).squeeze(-1) + t.unsqueeze(-2)) <= b


@given(token_sets(), gst.se3_elements(max_translation=1e3))
def test_to_global_is_equivariant(tokens, g):
    """to_global(tokens.transform(g)) = rho(g) to_global(tokens): decanonicalization is equivariant."""
    assert_equivariant(lambda tok: tok.to_global(), (tokens,), "tokens", by_representation(tokens.feature_type), g=g)


@given(token_sets(dtype=torch.float32), gst.se3_elements(max_translation=1e3))
def test_to_global_is_equivariant_float32(tokens, g):
    assert_equivariant(lambda tok: tok.to_global(), (tokens,), "tokens", by_representation(tokens.feature_type), g=g)


@settings(max_examples=100)
@given(token_sets(batch_shape=(2,)), gst.se3_elements(batch_shape=(2,)))
def test_from_global_is_invariant_in_features(tokens, g):
    """Canonicalization: from_global(rho(g) f, g P) has the same features, poses g P."""
    ft = tokens.feature_type
    f = tokens.to_global()

    def canonicalize(f, P):
        return GeometricTokens.from_global(f, P, ft, tokens.mask)

    assert_equivariant(canonicalize, (f, tokens.poses), (by_representation(ft), "poses"), "tokens", g=g)


@given(token_sets(), gst.se3_elements(), gst.se3_elements())
def test_transform(tokens, g1, g2):
    moved = tokens.transform(g1)
    assert moved.features is tokens.features  # canonical features are unchanged (not even copied)
    assert moved.mask is tokens.mask and moved.feature_type == tokens.feature_type
    want = g1.unsqueeze(-1) @ tokens.poses if tokens.batch_shape else g1 @ tokens.poses
    b = _bound(tokens) + default_tolerance(torch.float64).bound(float(g1.translation.abs().max()))
    assert _max_err(moved.poses.rotation, want.rotation) <= b
    assert _max_err(moved.poses.translation, want.translation) <= b
    # an action: (g2 g1).x = g2.(g1.x)
    two = tokens.transform(g1).transform(g2)
    one = tokens.transform(g2 @ g1)
    b2 = b + default_tolerance(torch.float64).bound(float(g2.translation.abs().max()))
    assert _max_err(two.poses.translation, one.poses.translation) <= b2
    assert _max_err(two.poses.rotation, one.poses.rotation) <= b2


def test_transform_per_batch_element_and_dtype():
    ft = FeatureType.parse("2s+1v+1p")
    P = SE3.random((3, 4), generator=torch.Generator().manual_seed(0))
    tokens = GeometricTokens(torch.randn(3, 4, ft.dim), P, ft)
    g = SE3.random((3,), generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    moved = tokens.transform(g)  # float64 element on float32 tokens: cast to the tokens' dtype
    assert moved.dtype == torch.float32 and moved.poses.dtype == torch.float32
    for b in range(3):
        expected = g[b].to(dtype=torch.float32) @ P[b]
        torch.testing.assert_close(moved.poses.rotation[b], expected.rotation)
        torch.testing.assert_close(moved.poses.translation[b], expected.translation)
    with pytest.raises(ValueError, match="does not broadcast to the tokens' batch shape"):
        tokens.transform(SE3.identity((2,)))
    with pytest.raises(ValueError, match="does not broadcast"):
        tokens.transform(SE3.identity((3, 4)))  # the token axis is not part of g's shape
    with pytest.raises(TypeError, match="g: expected a geotok.groups.SE3"):
        tokens.transform(torch.eye(4))  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# cat, indexing, moves, autograd
# ----------------------------------------------------------------------------------------------


def _tokens(batch=(2,), n=3, ft="2s+1v+1p+1x2e", mask=None, dtype=torch.float32, seed=0):
    ft = FeatureType.parse(ft)
    gen = torch.Generator().manual_seed(seed)
    P = SE3.random(batch + (n,), generator=gen, dtype=dtype)
    return GeometricTokens(torch.randn(batch + (n, ft.dim), generator=gen, dtype=dtype), P, ft, mask)


def test_cat():
    a = _tokens(n=3, seed=0)
    b = _tokens(n=2, seed=1, mask=torch.tensor([[True, False], [False, True]]))
    c = GeometricTokens.cat([a, b])
    assert c.num_tokens == 5 and c.batch_shape == (2,)
    assert torch.equal(c.features, torch.cat([a.features, b.features], dim=-2))
    assert torch.equal(c.poses.rotation[:, 3:], b.poses.rotation)
    assert torch.equal(c.poses.translation[:, :3], a.poses.translation)
    assert c.mask.tolist() == [[True, True, True, True, False], [True, True, True, False, True]]
    assert GeometricTokens.cat([a, a]).mask is None
    assert GeometricTokens.cat([a]) is a
    assert GeometricTokens.cat([a, b], dim=1).num_tokens == 5
    with pytest.raises(ValueError, match="dim: expected the token axis"):
        GeometricTokens.cat([a, b], dim=0)
    with pytest.raises(ValueError, match=r"tokens\[1\] has feature type '3s'"):
        GeometricTokens.cat([a, _tokens(ft="3s")])
    with pytest.raises(ValueError, match=r"tokens\[1\] has batch shape \(3,\)"):
        GeometricTokens.cat([a, _tokens(batch=(3,))])
    with pytest.raises(ValueError, match="dtype"):
        GeometricTokens.cat([a, _tokens(dtype=torch.float64)])
    with pytest.raises(ValueError, match="at least one"):
        GeometricTokens.cat([])
    with pytest.raises(TypeError, match=r"tokens\[1\]"):
        GeometricTokens.cat([a, a.features])  # type: ignore[list-item]


@settings(max_examples=50)
@given(token_sets(batch_shape=(3,)), gst.se3_elements(batch_shape=(3,)))
def test_cat_commutes_with_transform(tokens, g):
    both = GeometricTokens.cat([tokens, tokens.transform(g)])
    assert_equivariant(lambda t: GeometricTokens.cat([t, t.transform(g)]).to_global(), (tokens,), "tokens",
                       by_representation(tokens.feature_type), g=g)  # fmt: skip
    assert both.num_tokens == 2 * tokens.num_tokens


def test_indexing():
    mask = torch.rand(4, 2, 5) < 0.5
    t = _tokens(batch=(4, 2), n=5, mask=mask)
    first = t[0]
    assert first.batch_shape == (2,) and first.num_tokens == 5
    assert torch.equal(first.features, t.features[0]) and torch.equal(first.mask, mask[0])
    assert torch.equal(first.poses.rotation, t.poses.rotation[0])
    sub = t[1:3, 1]
    assert sub.batch_shape == (2,) and torch.equal(sub.features, t.features[1:3, 1])
    sel = t[torch.tensor([True, False, True, True])]
    assert sel.batch_shape == (3, 2) and torch.equal(sel.poses.translation, t.poses.translation[[0, 2, 3]])
    idx = t[torch.tensor([3, 0])]
    assert torch.equal(idx.features, t.features[[3, 0]])
    toks = t[:, :, 1:4]  # explicit token index after all batch axes
    assert toks.batch_shape == (4, 2) and toks.num_tokens == 3
    assert torch.equal(toks.features, t.features[:, :, 1:4]) and torch.equal(toks.mask, mask[:, :, 1:4])
    assert torch.equal(t[0, 1, [0, 4]].poses.rotation, t.poses.rotation[0, 1, [0, 4]])
    with pytest.raises(IndexError, match="drop"):
        t[0, 0, 2]
    for scalar in (np.int64(2), torch.tensor(2), True):  # any integer scalar would drop the token axis
        with pytest.raises(IndexError, match="drop"):
            t[0, 0, scalar]
    assert t[np.int64(1)].batch_shape == (2,)  # on a batch axis an integer scalar is fine
    with pytest.raises(IndexError, match="too many"):
        t[0, 0, 0:1, 0]
    with pytest.raises(IndexError, match="Ellipsis"):
        t[..., 0:2]
    with pytest.raises(IndexError, match="boolean"):
        t[torch.ones(4, 2, dtype=torch.bool)]
    # no batch axes: a single index addresses the tokens
    u = _tokens(batch=(), n=5)
    assert u[1:3].num_tokens == 2 and len(u) == 5


def test_to_detach_and_autograd():
    t = _tokens(mask=torch.ones(2, 3, dtype=torch.bool))
    d = t.to(torch.float64)
    assert d.dtype == torch.float64 and d.poses.dtype == torch.float64 and d.mask.dtype == torch.bool
    assert t.to(dtype=torch.float64).dtype == torch.float64 and t.to("cpu").device == torch.device("cpu")
    with pytest.raises(TypeError, match="floating"):
        t.to(torch.int64)
    # gradients flow to features, rotations and translations
    feats = t.features.clone().requires_grad_(True)
    R = t.poses.rotation.clone().requires_grad_(True)
    tr = t.poses.translation.clone().requires_grad_(True)
    tok = GeometricTokens(feats, SE3.unchecked(R, tr), t.feature_type)
    g = SE3.random((2,), generator=torch.Generator().manual_seed(3))
    out = tok.transform(g).to_global().square().sum()
    out.backward()
    for grad in (feats.grad, R.grad, tr.grad):
        assert grad is not None and bool(torch.isfinite(grad).all()) and grad.abs().sum() > 0
    det = tok.detach()
    assert not det.features.requires_grad and not det.poses.rotation.requires_grad
    assert not det.poses.translation.requires_grad


def test_gradcheck_to_global():
    ft = FeatureType.parse("1s+1v+1p+1x2e")
    gen = torch.Generator().manual_seed(0)
    P = SE3.random((2,), generator=gen, dtype=torch.float64)
    z = torch.randn(2, ft.dim, generator=gen, dtype=torch.float64, requires_grad=True)
    t = P.translation.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda z, t: GeometricTokens(z, SE3.unchecked(P.rotation, t), ft).to_global(), (z, t))


def test_properties_and_repr():
    mask = torch.tensor([[True, False, True], [True, True, True]])
    t = _tokens(mask=mask)
    assert t.batch_shape == (2,) and t.num_tokens == 3 and t.dtype == torch.float32
    assert t.device == torch.device("cpu") and len(t) == 3
    assert torch.equal(t.valid_mask(), mask)
    assert t.with_mask(None).valid_mask().all() and t.with_mask(None).valid_mask().shape == (2, 3)
    parts = t.split()
    assert parts.vectors.shape == (2, 3, 1, 3) and parts.irreps[2].shape == (2, 3, 1, 5)
    r = repr(t)
    assert "num_tokens=3" in r and "'2s+1v+1p+1x2e'" in r and "5/6 valid" in r
    w = t.with_features(torch.zeros(2, 3, 4), "4s")
    assert w.feature_type == FeatureType(4) and w.poses is t.poses and w.mask is t.mask
    assert GeometricTokens(t.features, t.poses, "2s+1v+1p+1x2e").feature_type == t.feature_type


# ----------------------------------------------------------------------------------------------
# bad inputs
# ----------------------------------------------------------------------------------------------


def test_bad_inputs():
    ft = FeatureType.parse("2s+1v+1p")
    P = SE3.random((2, 3))
    z = torch.randn(2, 3, ft.dim)
    with pytest.raises(ValueError, match="features has 7 channels .* feature_type '2s\\+1v\\+1p' has dim 8"):
        GeometricTokens(torch.randn(2, 3, 7), P, ft)
    with pytest.raises(ValueError, match=r"features must have shape \(\.\.\., N, C\)"):
        GeometricTokens(torch.randn(8), P, ft)
    with pytest.raises(TypeError, match="features: expected a floating-point"):
        GeometricTokens(torch.zeros(2, 3, 8, dtype=torch.long), P, ft)
    with pytest.raises(TypeError, match="features: expected a torch.Tensor"):
        GeometricTokens(z.tolist(), P, ft)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"poses must have shape \(2, 3\).* got \(2, 4\)"):
        GeometricTokens(z, SE3.random((2, 4)), ft)
    with pytest.raises(ValueError, match=r"poses must have shape \(2, 3\).* got \(3,\)"):
        GeometricTokens(z, SE3.random((3,)), ft)  # batch mismatch, even if it would broadcast
    with pytest.raises(TypeError, match="poses: expected a geotok.groups.SE3"):
        GeometricTokens(z, P.as_matrix(), ft)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="poses has dtype torch.float64 but features has dtype torch.float32"):
        GeometricTokens(z, P.to(dtype=torch.float64), ft)
    with pytest.raises(TypeError, match="mask must have dtype torch.bool"):
        GeometricTokens(z, P, ft, torch.ones(2, 3))
    with pytest.raises(TypeError, match="mask: expected a bool torch.Tensor or None"):
        GeometricTokens(z, P, ft, [[True] * 3] * 2)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"mask must have shape \(2, 3\)"):
        GeometricTokens(z, P, ft, torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(TypeError, match="feature_type: expected a FeatureType"):
        GeometricTokens(z, P, 8)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="cannot parse"):
        GeometricTokens(z, P, "8 scalars")
    # from_global names its own arguments
    with pytest.raises(ValueError, match="global_features: expected shape"):
        GeometricTokens.from_global(torch.randn(2, 3, 5), P, ft)
    with pytest.raises(ValueError, match="poses must have shape"):
        GeometricTokens.from_global(z, SE3.random((3,)), ft)
    with pytest.raises(ValueError, match="poses has dtype"):
        GeometricTokens.from_global(z, P.to(dtype=torch.float64), ft)
    with pytest.raises(TypeError, match="poses: expected a geotok.groups.SE3"):
        GeometricTokens.from_global(z, None, ft)  # type: ignore[arg-type]
    # with_features validates like the constructor
    with pytest.raises(ValueError, match="features has 5 channels"):
        GeometricTokens(z, P, ft).with_features(torch.randn(2, 3, 5))
