"""FeatureType and FeatureParts: string form, layout, split/join, heads, action, validation."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import FeatureParts, FeatureType
from geotok.features import FeatureBlock
from geotok.groups import SE3, DirectSumRep, PointRep, ScalarRep, VectorRep, WignerDRep
from geotok.testing import assert_equivariant, by_representation
from geotok.testing import strategies as gst
from geotok.testing.tolerances import default_tolerance

# ----------------------------------------------------------------------------------------------
# strategies
# ----------------------------------------------------------------------------------------------

counts = st.integers(0, 6)


@st.composite
def feature_types(draw, max_l: int = 4, allow_empty: bool = True) -> FeatureType:
    degrees = draw(st.lists(st.integers(1, max_l), unique=True, max_size=3))
    irreps = tuple((l, draw(st.integers(1, 3))) for l in degrees)
    ft = FeatureType(draw(counts), draw(counts), draw(counts), irreps)
    if not allow_empty and ft.is_empty:
        ft = FeatureType(1, 0, 1)
    return ft


def _rand(shape, dtype=torch.float64, seed=0, scale=1.0):
    gen = torch.Generator().manual_seed(seed)
    return scale * torch.randn(*shape, generator=gen, dtype=torch.float64).to(dtype)


# ----------------------------------------------------------------------------------------------
# string form
# ----------------------------------------------------------------------------------------------


def test_parse_example():
    ft = FeatureType.parse("64s+64v+64p+8x2e")
    assert ft == FeatureType(64, 64, 64, ((2, 8),))
    assert ft.dim == 64 + 192 + 192 + 40
    assert str(ft) == "64s+64v+64p+8x2e"
    assert repr(ft) == "FeatureType('64s+64v+64p+8x2e')"


@given(feature_types())
def test_str_parse_round_trip(ft):
    assert FeatureType.parse(str(ft)) == ft
    assert str(FeatureType.parse(str(ft))) == str(ft)


def test_parse_variants():
    assert FeatureType.parse(" 3s + 2v ") == FeatureType(3, 2)
    assert FeatureType.parse("2x2") == FeatureType(irreps=((2, 2),))  # parity letter optional
    assert FeatureType.parse("1x3o+2x2e") == FeatureType(irreps=((3, 1), (2, 2)))  # irreps keep order
    assert FeatureType.parse("") == FeatureType()
    assert str(FeatureType()) == ""
    assert FeatureType.parse("0s+4p") == FeatureType(points=4)
    assert str(FeatureType.parse("0s+4p")) == "4p"


@pytest.mark.parametrize(
    "spec, match",
    [
        ("4q", "cannot parse"),
        ("4v+4s", "out of order"),
        ("4s+4s", "out of order or repeated"),
        ("2x2o", "parity"),
        ("1x1e", "parity"),
        ("1x0e", "l = 0"),
        ("1x2e+3x2e", "twice"),
        ("s", "cannot parse"),
        ("4s++4v", "cannot parse"),
        ("2x2e+4s", "out of order"),
    ],
)
def test_parse_errors(spec, match):
    with pytest.raises(ValueError, match=match):
        FeatureType.parse(spec)


def test_parse_type_error():
    with pytest.raises(TypeError, match="spec"):
        FeatureType.parse(64)  # type: ignore[arg-type]


def test_constructor_validation():
    with pytest.raises(ValueError, match="scalars"):
        FeatureType(scalars=-1)
    with pytest.raises(TypeError, match="vectors"):
        FeatureType(vectors=1.5)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="points"):
        FeatureType(points=True)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="l >= 1"):
        FeatureType(irreps=((0, 3),))
    with pytest.raises(ValueError, match="twice"):
        FeatureType(irreps=((2, 1), (2, 3)))
    with pytest.raises(ValueError, match="pair"):
        FeatureType(irreps=(2,))  # type: ignore[arg-type]
    # zero multiplicities are dropped, mappings accepted
    assert FeatureType(irreps=((2, 0), (3, 1))) == FeatureType(irreps=((3, 1),))
    assert FeatureType(irreps={2: 1}) == FeatureType(irreps=((2, 1),))
    assert hash(FeatureType.parse("1s+1v")) == hash(FeatureType(1, 1))


# ----------------------------------------------------------------------------------------------
# layout, slices, split / join
# ----------------------------------------------------------------------------------------------


def test_layout_and_slices():
    ft = FeatureType.parse("2s+1v+2p+1x2e+2x1o")
    assert ft.dim == 2 + 3 + 6 + 5 + 6
    assert ft.scalar_slice == slice(0, 2)
    assert ft.vector_slice == slice(2, 5)
    assert ft.point_slice == slice(5, 11)
    assert ft.irreps_slice == slice(11, 22)
    assert ft.irrep_slices == {2: slice(11, 16), 1: slice(16, 22)}
    assert ft.irrep_slice(1) == slice(16, 22)
    assert ft.irrep_multiplicity(2) == 1 and ft.irrep_multiplicity(5) == 0
    with pytest.raises(KeyError):
        ft.irrep_slice(3)
    x = torch.arange(ft.dim, dtype=torch.float64)
    parts = ft.split(x)
    assert parts.scalars.tolist() == [0, 1]
    assert parts.vectors.tolist() == [[2, 3, 4]]
    assert parts.points.tolist() == [[5, 6, 7], [8, 9, 10]]
    assert parts.irreps[2].tolist() == [[11, 12, 13, 14, 15]]
    assert parts.irreps[1].tolist() == [[16, 17, 18], [19, 20, 21]]


def test_blocks_of_a_layout():
    ft = FeatureType.parse("2s+1v+2p+1x2e+2x1o")
    blocks = ft.blocks()
    assert [(b.kind, b.slice, b.multiplicity, b.l) for b in blocks] == [
        ("scalars", slice(0, 2), 2, 0),
        ("vectors", slice(2, 5), 1, 1),
        ("points", slice(5, 11), 2, 1),
        ("irreps", slice(11, 16), 1, 2),
        ("irreps", slice(16, 22), 2, 1),
    ]
    assert [b.channel_dim for b in blocks] == [1, 3, 3, 5, 3]
    assert FeatureType.parse("3p").blocks() == (FeatureBlock("points", slice(0, 9), 3, 1),)
    assert FeatureType().blocks() == ()


@given(gst.feature_types(max_multiplicity=3, max_degree=3))
def test_blocks_tile_the_layout_and_carry_the_action(ft):
    """The blocks are the non-empty kinds in layout order, tile [0, dim) and act like the representation."""
    blocks = ft.blocks()
    assert all(b.multiplicity > 0 for b in blocks)
    assert [b.slice.start for b in blocks] == [0] + [b.slice.stop for b in blocks[:-1]]
    assert (blocks[-1].slice.stop if blocks else 0) == ft.dim
    assert all(b.width == b.slice.stop - b.slice.start == b.multiplicity * (2 * b.l + 1) for b in blocks)
    order = {"scalars": 0, "vectors": 1, "points": 2, "irreps": 3}
    assert [order[b.kind] for b in blocks] == sorted(order[b.kind] for b in blocks)
    assert [(b.l, b.multiplicity) for b in blocks if b.kind == "irreps"] == list(ft.irreps)
    named = {"scalars": ft.scalar_slice, "vectors": ft.vector_slice, "points": ft.point_slice}
    assert all(b.slice == named[b.kind] for b in blocks if b.kind != "irreps")
    assert [r.dim for r in ft.representation.reps] == [b.width for b in blocks]


@given(feature_types(), gst.batch_shapes(max_dims=3, max_side=3))
def test_split_join_round_trip(ft, batch):
    x = _rand(tuple(batch) + (ft.dim,))
    parts = ft.split(x)
    b = tuple(batch)
    assert parts.scalars.shape == b + (ft.scalars,)
    assert parts.vectors.shape == b + (ft.vectors, 3)
    assert parts.points.shape == b + (ft.points, 3)
    assert set(parts.irreps) == {l for l, _ in ft.irreps}
    for l, m in ft.irreps:
        assert parts.irreps[l].shape == b + (m, 2 * l + 1)
    assert torch.equal(ft.join(parts), x)
    # split gives views: no copy for the parts
    if ft.vectors and x.numel():
        assert parts.vectors.data_ptr() == x[..., ft.vector_slice].data_ptr()


def test_join_errors():
    ft = FeatureType.parse("2s+1v+1p+1x2e")
    parts = ft.split(torch.zeros(4, ft.dim))
    with pytest.raises(TypeError, match="parts"):
        ft.join({"scalars": parts.scalars})  # type: ignore[arg-type]
    bad = FeatureParts(parts.scalars, parts.vectors[..., :2], parts.points, parts.irreps)
    with pytest.raises(ValueError, match="parts.vectors"):
        ft.join(bad)
    bad = FeatureParts(parts.scalars[:3], parts.vectors, parts.points, parts.irreps)
    with pytest.raises(ValueError, match="batch shape"):
        ft.join(bad)
    bad = FeatureParts(parts.scalars, parts.vectors, parts.points, {})
    with pytest.raises(ValueError, match=r"parts.irreps\[2\]: expected 5 channels .*got None"):
        ft.join(bad)
    bad = FeatureParts(parts.scalars, parts.vectors, parts.points, {**parts.irreps, 3: torch.zeros(4, 1, 7)})
    with pytest.raises(ValueError, match="degrees"):
        ft.join(bad)
    bad = FeatureParts(parts.scalars.double(), parts.vectors, parts.points, parts.irreps)
    with pytest.raises(ValueError, match="dtype"):
        ft.join(bad)


def test_check_features_errors():
    ft = FeatureType.parse("2s+1v")
    with pytest.raises(ValueError, match=r"feats: expected shape \(\.\.\., 5\)"):
        ft.check_features(torch.zeros(3, 4), "feats")
    with pytest.raises(TypeError, match="feats: expected a floating-point"):
        ft.check_features(torch.zeros(3, 5, dtype=torch.long), "feats")
    with pytest.raises(TypeError, match="feats: expected a torch.Tensor"):
        ft.check_features([0.0] * 5, "feats")
    with pytest.raises(ValueError, match="x: expected shape"):
        ft.split(torch.zeros(6))
    with pytest.raises(ValueError, match="x: expected shape"):
        ft.apply(SE3.identity(), torch.zeros(6))


# ----------------------------------------------------------------------------------------------
# heads and arithmetic
# ----------------------------------------------------------------------------------------------


@given(feature_types(), st.integers(1, 4))
def test_per_head_scaled(ft, h):
    big = ft.scaled(h)
    assert big.per_head(h) == ft
    assert big.dim == h * ft.dim
    assert ft.scaled(1) == ft and ft.scaled(0).is_empty


def test_per_head_errors():
    ft = FeatureType.parse("64s+63v+64p+8x2e")
    with pytest.raises(ValueError, match="vectors = 63 is not divisible by num_heads = 8"):
        ft.per_head(8)
    with pytest.raises(ValueError, match="l=2 multiplicity = 8 is not divisible by num_heads = 3"):
        FeatureType.parse("3s+8x2e").per_head(3)
    with pytest.raises(ValueError, match="num_heads"):
        ft.per_head(0)
    with pytest.raises(ValueError, match="k: expected a non-negative int"):
        ft.scaled(-1)
    assert FeatureType.parse("64s+64v+64p+8x2e").per_head(8) == FeatureType.parse("8s+8v+8p+1x2e")


def test_add():
    a = FeatureType.parse("2s+1v+1x2e")
    b = FeatureType.parse("1s+2p+1x3o+2x2e")
    assert a + b == FeatureType(3, 1, 2, ((2, 3), (3, 1)))
    assert a + FeatureType() == a
    assert (a + b).dim == a.dim + b.dim
    with pytest.raises(TypeError):
        a + 1  # type: ignore[operator]


def test_is_empty():
    assert FeatureType().is_empty
    assert not FeatureType(points=1).is_empty


# ----------------------------------------------------------------------------------------------
# the action
# ----------------------------------------------------------------------------------------------


def test_representation():
    ft = FeatureType.parse("2s+1v+3p+2x2e")
    rep = ft.representation
    assert isinstance(rep, DirectSumRep)
    assert rep.reps == (ScalarRep(2), VectorRep(1), PointRep(3), WignerDRep(2, 2))
    assert rep.dim == ft.dim
    assert ft.representation is rep  # built once
    assert FeatureType().representation.dim == 0


@given(feature_types(allow_empty=False), gst.se3_elements(dtype=torch.float64), gst.se3_elements(dtype=torch.float64))
def test_apply_is_an_action(ft, g1, g2):
    x = _rand((4, ft.dim), seed=ft.dim)
    tol = default_tolerance(torch.float64)
    lhs = ft.apply(g1 @ g2, x)
    rhs = ft.apply(g1, ft.apply(g2, x))
    assert (lhs - rhs).abs().max() <= tol.bound(rhs.abs().max().item())
    back = ft.apply_inverse(g1, ft.apply(g1, x))
    assert (back - x).abs().max() <= tol.bound(float(g1.translation.abs().max()) + x.abs().max().item())


@given(feature_types(allow_empty=False), gst.se3_elements(dtype=torch.float64))
def test_apply_acts_part_by_part(ft, g):
    x = _rand((3, ft.dim), seed=1)
    y = ft.split(ft.apply(g, x))
    p = ft.split(x)
    R, t = g.rotation, g.translation
    tol = default_tolerance(torch.float64)
    torch.testing.assert_close(y.scalars, p.scalars, atol=0, rtol=0)
    torch.testing.assert_close(y.vectors, p.vectors @ R.T, atol=tol.atol, rtol=tol.rtol)
    scale = 1.0 + float(t.abs().max())
    torch.testing.assert_close(y.points, p.points @ R.T + t, atol=tol.bound(scale), rtol=0)
    for l, m in ft.irreps:
        D = WignerDRep(l).matrix(g)
        torch.testing.assert_close(y.irreps[l], p.irreps[l] @ D.T, atol=tol.atol, rtol=tol.rtol)


@given(feature_types(allow_empty=False), gst.se3_elements(dtype=torch.float64, max_translation=1e3))
def test_apply_float32_matches_float64(ft, g):
    """float32 results agree with the float64 action to the float32 tolerance, large translations included."""
    x = _rand((5, ft.dim), seed=3)
    want = ft.apply(g, x)
    got = ft.apply(g.to(dtype=torch.float32), x.to(torch.float32))
    assert got.dtype == torch.float32
    tol = default_tolerance(torch.float32)
    assert (got.double() - want).abs().max() <= tol.bound(want.abs().max().item())
    # float64 elements act on float32 features in float32 (the result keeps the features' dtype)
    assert ft.apply(g, x.to(torch.float32)).dtype == torch.float32


@settings(max_examples=50)
@given(feature_types(allow_empty=False))
def test_apply_with_helper(ft):
    """``to_global``-style map (z, P) -> rho(P) z is equivariant: z invariant, P left-multiplied."""
    z = _rand((2, 3, ft.dim), seed=5)
    P = SE3.random((2, 3), generator=torch.Generator().manual_seed(ft.dim), dtype=torch.float64)
    assert_equivariant(ft.apply, (P, z), ("poses", None), by_representation(ft), n_samples=3, g_shape=(2,),
                       translation_scale=10.0)  # fmt: skip


# ----------------------------------------------------------------------------------------------
# per-head layout
# ----------------------------------------------------------------------------------------------


@given(feature_types(allow_empty=False), st.integers(1, 3), gst.batch_shapes(max_dims=2, max_side=3), gst.se3_elements())
def test_split_heads_is_equivariant_and_invertible(base, h, batch, g):
    ft = base.scaled(h)
    x = _rand(tuple(batch) + (ft.dim,), seed=ft.dim + h)
    xh = ft.split_heads(x, h)
    head = ft.per_head(h)
    assert xh.shape == tuple(batch) + (h, head.dim)
    assert torch.equal(ft.merge_heads(xh), x)
    # each head is laid out by the per-head type: acting per head = acting on the whole
    want = ft.split_heads(ft.apply(g, x), h)
    got = head.apply(g, xh)
    tol = default_tolerance(torch.float64)
    assert (got - want).abs().max() <= tol.bound(1.0 + float(x.abs().max()) + 2 * float(g.translation.abs().max()))
    # head k holds the k-th chunk of the vectors
    if ft.vectors:
        per = head.vectors
        torch.testing.assert_close(head.split(xh[..., h - 1, :]).vectors, ft.split(x).vectors[..., (h - 1) * per:, :])


def test_split_heads_errors():
    ft = FeatureType.parse("4s+2v")
    with pytest.raises(ValueError, match="vectors = 2 is not divisible by num_heads = 4"):
        ft.split_heads(torch.zeros(10), 4)
    with pytest.raises(ValueError, match="x: expected shape"):
        ft.split_heads(torch.zeros(9), 2)
    with pytest.raises(ValueError, match=r"num_heads, head_dim"):
        ft.merge_heads(torch.zeros(10))
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 5\)"):
        ft.merge_heads(torch.zeros(2, 4))
    assert FeatureType().split_heads(torch.zeros(3, 0), 2).shape == (3, 2, 0)
    assert FeatureType().merge_heads(torch.zeros(3, 2, 0)).shape == (3, 0)


def test_numpy_integers_accepted():
    np = pytest.importorskip("numpy")
    ft = FeatureType(np.int64(2), torch.tensor(3).item(), np.int32(1), ((np.int64(2), np.int64(1)),))
    assert ft == FeatureType(2, 3, 1, ((2, 1),)) and type(ft.scalars) is int
