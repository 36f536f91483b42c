"""geotok.interop.escnn: field types, the basis change against escnn's own action, and an escnn MLP
sandwiched between tokens (SE(3)-equivariant)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings

from geotok import FeatureType
from geotok.groups import wigner_d
from geotok.testing import assert_equivariant
from geotok.testing import strategies as gst
from geotok.tokens import GeometricTokens

pytest.importorskip("escnn")
import escnn.nn as enn  # noqa: E402

ies = pytest.importorskip("geotok.interop.escnn")


@settings(max_examples=10, deadline=None)
@given(gst.feature_types(max_degree=3))
def test_field_type_round_trip(ft):
    field = ies.field_type_from_feature_type(ft)
    assert field.size == ft.dim
    if not ft.irrep_multiplicity(1):  # degree-1 irreps are irrep(1) fields like vectors
        assert ies.feature_type_from_field_type(field, points=ft.points) == ft


@settings(max_examples=15, deadline=None)
@given(gst.rotations(kinds=("haar", "near_identity", "near_pi", "pi", "pi_axis")))
def test_basis_change_intertwines(R):
    """Q_l D_escnn(R) Q_l^T = D_geotok(R) for l = 1, 2, 3; for l = 1 a signed permutation ((y, z, x) order)."""
    G = ies.so3_gspace(3).fibergroup
    g = ies.escnn_element(R, ies.so3_gspace(3))
    for l in (1, 2, 3):
        Q = ies.escnn_basis(l)
        De = torch.as_tensor(G.irrep(l)(g), dtype=torch.float64)
        torch.testing.assert_close(Q @ De @ Q.T, wigner_d(l, R), atol=1e-7, rtol=0)
    assert torch.equal(ies.escnn_basis(1).abs(), torch.tensor([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=torch.float64))


@settings(max_examples=10, deadline=None)
@given(
    tokens=gst.token_sets(gst.feature_types(max_degree=2), (2,), 3, mask=True, far=True),
    g=gst.global_elements(),
)
def test_tokens_to_escnn_matches_escnn_action(tokens, g):
    """Moving the tokens by g moves their escnn tensor by escnn's own transform of R_g; round trip exact.

    escnn converts the matrix to its own parametrization, which costs it ~1e-8 near the identity
    (see tests/groups/test_reps.py); a wrong basis would show as O(1) differences."""
    gt, frame = ies.tokens_to_escnn(tokens)
    moved, _ = ies.tokens_to_escnn(tokens.transform(g))
    want = gt.type.transform(gt.tensor, ies.escnn_element(g.rotation, gt.type.gspace))
    scale = 1.0 + float(gt.tensor.abs().max())
    torch.testing.assert_close(moved.tensor, want, atol=1e-6 * scale, rtol=0)
    back = ies.tokens_from_escnn(gt, frame, tokens.feature_type)
    torch.testing.assert_close(back.features, tokens.features, atol=1e-9 * scale, rtol=0)


class EscnnSandwich(torch.nn.Module):
    """tokens -> escnn equivariant MLP (Linear, norm nonlinearity, Linear) -> tokens."""

    def __init__(self, ft_in: FeatureType, ft_out: FeatureType) -> None:
        super().__init__()
        self.ft_in, self.ft_out = ft_in, ft_out
        gs = ies.so3_gspace(2)
        G = gs.fibergroup
        fin = ies.field_type_from_feature_type(ft_in, gs)
        hidden = enn.FieldType(gs, [G.irrep(1)] * 3 + [G.irrep(2)] * 2)
        self.mlp = enn.SequentialModule(
            enn.Linear(fin, hidden), enn.NormNonLinearity(hidden, function="n_sigmoid"),
            enn.Linear(hidden, ies.field_type_from_feature_type(ft_out, gs)),
        )
        self.input_types, self.output_types = (ft_in,), ft_out

    def forward(self, tokens: GeometricTokens) -> GeometricTokens:
        x, frame = ies.tokens_to_escnn(tokens)
        y = self.mlp(x)
        return ies.tokens_from_escnn(y, frame, self.ft_out)


@pytest.fixture(scope="module")
def sandwich():
    torch.manual_seed(0)
    return EscnnSandwich(FeatureType(2, 1, 1, ((2, 1),)), FeatureType(1, 1, 1, ((2, 1),))).double().eval()


@settings(max_examples=8, deadline=None)
@given(tokens=gst.token_sets(FeatureType(2, 1, 1, ((2, 1),)), (2,), 3, mask=True, far=True), g=gst.global_elements())
def test_escnn_sandwich_is_se3_equivariant(sandwich, tokens, g):
    """In float64 (the escnn modules cast with .double()), with the float64 tolerance."""
    out = sandwich(tokens)
    assert out.feature_type == sandwich.ft_out
    assert_equivariant(sandwich, (tokens,), g=g)


def test_basis_change_is_needed(monkeypatch):
    """Not vacuous: without the basis change (geotok's (x, y, z) read as escnn's (y, z, x)) the escnn
    tensor of moved tokens is not escnn's transform of the tensor. (An MLP of escnn Linear layers and
    norm nonlinearities would not notice: its degree-preserving maps commute with any basis.)"""
    monkeypatch.setattr(ies, "_change_basis", lambda x, ft, to_escnn: x)
    from geotok.groups import SE3

    gen = torch.Generator().manual_seed(3)
    ft = FeatureType(1, 2, 1, ((2, 1),))
    tokens = GeometricTokens(torch.randn(2, 3, ft.dim, generator=gen, dtype=torch.float64),
                             SE3.random((2, 3), generator=gen, dtype=torch.float64), ft)
    g = SE3.random((), generator=gen, dtype=torch.float64)
    gt, _ = ies.tokens_to_escnn(tokens)
    moved, _ = ies.tokens_to_escnn(tokens.transform(g))
    want = gt.type.transform(gt.tensor, ies.escnn_element(g.rotation, gt.type.gspace))
    assert (moved.tensor - want).abs().max() > 1e-2


def test_errors_name_the_argument():
    with pytest.raises(ValueError, match="field_type"):
        ies.tokens_to_escnn(
            GeometricTokens(torch.zeros(1, 2, 3), __import__("geotok").groups.SE3.identity((1, 2)), "3s"),
            ies.field_type_from_feature_type("1v"),
        )
