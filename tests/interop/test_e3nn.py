"""geotok.interop.e3nn: types, basis and an e3nn layer sandwiched between tokens (SE(3)-equivariant)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import FeatureType
from geotok.groups import SE3
from geotok.testing import assert_equivariant, transform_tokens
from geotok.testing import strategies as gst

o3 = pytest.importorskip("e3nn.o3")
e3nn_nn = pytest.importorskip("e3nn.nn")
ie = pytest.importorskip("geotok.interop.e3nn")


@given(gst.feature_types(points=True, irreps=True, max_degree=3))
def test_irreps_round_trip(ft):
    """Exact for types without degree-1 irreps (in the world frame those are vectors: 1o either way)."""
    irreps = ie.irreps_from_feature_type(ft)
    assert irreps.dim == ft.dim
    back = ie.feature_type_from_irreps(irreps, points=ft.points) if not ft.irrep_multiplicity(1) else None
    if back is not None:
        assert back == ft


def test_irreps_of_a_type():
    assert ie.irreps_from_feature_type("4s+2v+1p+3x2e") == o3.Irreps("4x0e+2x1o+1x1o+3x2e")
    assert ie.feature_type_from_irreps("4x0e+3x1o+2x2e", points=1) == FeatureType(4, 2, 1, ((2, 2),))


@settings(max_examples=20)
@given(gst.feature_types(max_degree=3), gst.rotations(kinds=("haar", "near_identity", "near_pi", "pi")))
def test_basis_is_e3nn_basis(ft, R):
    """The world-frame action of a type (rotation part) is e3nn's D_from_matrix of its irreps.

    e3nn goes through Euler angles, accurate to ~1e-6 (see tests/groups/test_reps.py)."""
    D = ie.irreps_from_feature_type(ft).D_from_matrix(R)
    A, _ = ft.representation.affine(SE3(R, torch.zeros(3, dtype=R.dtype)))
    torch.testing.assert_close(D, A, atol=1e-5, rtol=0)


def test_bad_irreps_are_named():
    with pytest.raises(ValueError, match="parity"):
        ie.feature_type_from_irreps("2x1e")
    with pytest.raises(ValueError, match="layout order"):
        ie.feature_type_from_irreps("1x1o+2x0e")
    with pytest.raises(ValueError, match="points"):
        ie.feature_type_from_irreps("1x1o", points=2)
    assert ie.feature_type_from_irreps("2x1e", ignore_parity=True) == FeatureType(vectors=2)


def _gated_block(ft_in: FeatureType, ft_out: FeatureType) -> torch.nn.Module:
    """An e3nn equivariant layer: Linear -> Gate (scalars gate the l >= 1 fields) -> Linear."""
    hidden_l = o3.Irreps("4x1o+2x2e")
    gate = e3nn_nn.Gate("4x0e", [torch.tanh], "6x0e", [torch.sigmoid], hidden_l)
    return torch.nn.Sequential(
        o3.Linear(ie.irreps_from_feature_type(ft_in), gate.irreps_in),
        gate,
        o3.Linear(gate.irreps_out, ie.irreps_from_feature_type(ft_out)),
    )


FT_IN = FeatureType(2, 1, 2, ((2, 1),))
FT_OUT = FeatureType(2, 1, 2, ((2, 1),))


@pytest.fixture(scope="module")
def layer():
    """Built once: e3nn generates code for every Linear it builds (slow)."""
    torch.manual_seed(0)
    return ie.E3nnTokenLayer(_gated_block(FT_IN, FT_OUT), FT_IN, FT_OUT).double()


@settings(max_examples=8, deadline=None)
@given(
    tokens=gst.token_sets(FT_IN, gst.batch_shapes(1, 2, max_side=2), st.integers(1, 4), mask=True, empty_rows=True, far=True),
    g=gst.global_elements(),
)
def test_e3nn_sandwich_is_se3_equivariant(layer, tokens, g):
    """tokens -> world frame -> e3nn Gate block -> tokens: SE(3)-equivariant (points included)."""
    out = layer(tokens)
    assert out.feature_type == FT_OUT and out.mask is tokens.mask
    assert_equivariant(layer, (tokens,), g=g)  # the layer declares its types
    assert_equivariant(layer, (tokens,), transform_tokens, transform_tokens, g=g)


def test_e3nn_sandwich_is_not_trivially_invariant():
    """Not vacuous: a module that is not equivariant (a plain Linear on the world tensor) fails."""
    ft = FeatureType(2, 1, 1)
    gen = torch.Generator().manual_seed(0)
    from geotok import GeometricTokens

    tokens = GeometricTokens(torch.randn(2, 3, ft.dim, generator=gen, dtype=torch.float64),
                             SE3.random((2, 3), generator=gen, dtype=torch.float64), ft)
    layer = ie.E3nnTokenLayer(torch.nn.Linear(ft.dim, ft.dim).double(), ft, ft)
    with pytest.raises(AssertionError, match="not equivariant"):
        assert_equivariant(layer, (tokens,))


def test_positions_for_modules_that_mix_tokens():
    """pass_positions hands the module the token origins relative to the centre (1o)."""
    ft = FeatureType(1, 1)
    gen = torch.Generator().manual_seed(1)
    from geotok import GeometricTokens

    tokens = GeometricTokens(torch.randn(2, 4, ft.dim, generator=gen, dtype=torch.float64),
                             SE3.random((2, 4), generator=gen, dtype=torch.float64), ft)

    class MeanDisplacement(torch.nn.Module):  # a vector per token: its position relative to the centre
        def forward(self, x, pos):
            return torch.cat([x[..., :1], pos], dim=-1)

    layer = ie.E3nnTokenLayer(MeanDisplacement(), ft, ft, pass_positions=True)
    assert_equivariant(layer, (tokens,))
    world = layer(tokens).to_global()[..., 1:]
    torch.testing.assert_close(world.sum(-2), torch.zeros(2, 3, dtype=torch.float64), atol=1e-12, rtol=0)


def test_declared_irreps_are_checked():
    with pytest.raises(ValueError, match="irreps_in"):
        ie.E3nnTokenLayer(o3.Linear("2x0e", "2x0e"), "3s", "2s")
