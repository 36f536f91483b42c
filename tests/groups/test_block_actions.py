"""The one definition of rho(g) per kind of block: agrees with the dense affine form, inverts, composes."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import PointRep, VectorRep, WignerDRep, wigner_d
from geotok.groups.block_actions import BLOCK_KINDS, act_rows, rigid_motion_rows
from geotok.testing import strategies as gst
from geotok.testing.tolerances import default_tolerance

KINDS = ("scalars", "vectors", "points", "irreps")


def _operands(kind: str, g, l: int):
    R, t = g.rotation, g.translation
    return R, t, (wigner_d(l, R) if kind == "irreps" else None)


def _dense(kind: str, g, n: int, l: int):
    """(A, b) of the representation of n channels of ``kind`` (the dense oracle of geotok.groups.reps)."""
    if kind == "vectors":
        return VectorRep(n).affine(g)
    if kind == "points":
        return PointRep(n).affine(g)
    if kind == "irreps":
        return WignerDRep(l, n).affine(g)
    eye = torch.eye(n, dtype=g.dtype).expand(*g.shape, n, n)
    return eye, torch.zeros(*g.shape, n, dtype=g.dtype)


@settings(max_examples=30, deadline=None)
@given(
    kind=st.sampled_from(KINDS),
    n=st.integers(0, 4),
    l=st.integers(1, 3),
    batch=gst.batch_shapes(min_dims=1, max_dims=2, max_side=3),
    data=st.data(),
)
def test_act_rows_matches_dense_affine_and_inverts(kind, n, l, batch, data):
    g = data.draw(gst.se3_elements(batch_shape=batch, max_translation=10.0))
    d = 1 if kind == "scalars" else (2 * l + 1 if kind == "irreps" else 3)
    x = data.draw(gst.tensors(batch + (n, d)))
    R, t, D = _operands(kind, g, l)
    y = act_rows(kind, x, R, t, D)
    A, b = _dense(kind, g, n, l)
    want = (A @ x.reshape(*batch, n * d, 1))[..., 0] + b
    tol = default_tolerance(torch.float64)
    torch.testing.assert_close(y.reshape(*batch, n * d), want, atol=tol.bound(10.0), rtol=tol.rtol)
    back = act_rows(kind, y, R, t, D, inverse=True)
    torch.testing.assert_close(back, x, atol=tol.bound(10.0), rtol=tol.rtol)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(1, 5), m=st.integers(1, 6), data=st.data())
def test_points_flat_batch_kernel_equals_broadcast_form(n, m, data):
    """The fused multiply-add taken for one flat batch axis equals the broadcasting expression."""
    g = data.draw(gst.se3_elements(batch_shape=(m,), max_translation=100.0))
    x = data.draw(gst.tensors((m, n, 3)))
    flat = rigid_motion_rows(x, g.rotation, g.translation)
    broadcast = rigid_motion_rows(x[None], g.rotation[None], g.translation[None])[0]
    tol = default_tolerance(torch.float64)
    torch.testing.assert_close(flat, broadcast, atol=tol.bound(100.0), rtol=tol.rtol)


@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_inverse_element_acts_as_the_inverse(data):
    """act_rows with g^-1 = (R^T, -R^T t) equals act_rows(..., inverse=True): rho(g^-1) = rho(g)^-1."""
    g = data.draw(gst.se3_elements(batch_shape=(4,), max_translation=50.0))
    x = data.draw(gst.tensors((4, 3, 3)))
    gi = g.inverse()
    tol = default_tolerance(torch.float64)
    torch.testing.assert_close(
        act_rows("points", x, gi.rotation, gi.translation),
        act_rows("points", x, g.rotation, g.translation, inverse=True),
        atol=tol.bound(50.0),
        rtol=tol.rtol,
    )


def test_kinds_and_missing_operands():
    assert BLOCK_KINDS == KINDS
    x = torch.zeros(2, 3)
    assert act_rows("scalars", x) is x
    with pytest.raises(ValueError, match=r"kind: expected one of .*, got 'spinors'"):
        act_rows("spinors", x)
    with pytest.raises(ValueError, match=r"translation: expected a tensor to act on points, got None"):
        act_rows("points", x, torch.eye(3))
    with pytest.raises(ValueError, match=r"wigner: expected a tensor to act on irreps, got None"):
        act_rows("irreps", x)
