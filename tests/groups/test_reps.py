"""Representations: homomorphism, identity, inverse, affine form, Wigner-D cross-checks, SO(2), direct sums."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3, DirectSumRep, PointRep, ScalarRep, SO2Rep, VectorRep, WignerDRep
from geotok.groups.reps import Representation, wigner_d
from geotok.groups.so3 import so3_exp
from geotok.testing import assert_equivariant, by_representation
from geotok.testing import strategies as gst
from geotok.testing.tolerances import default_tolerance

# ----------------------------------------------------------------------------------------------
# strategies and helpers
# ----------------------------------------------------------------------------------------------

mult = st.integers(0, 4)


def simple_reps() -> st.SearchStrategy[Representation]:
    return st.one_of(
        mult.map(ScalarRep),
        mult.map(VectorRep),
        mult.map(PointRep),
        st.builds(WignerDRep, st.integers(0, 4), st.integers(0, 3)),
    )


def se3_reps() -> st.SearchStrategy[Representation]:
    return st.one_of(simple_reps(), st.lists(simple_reps(), min_size=0, max_size=4).map(DirectSumRep))


def _close(got: torch.Tensor, want: torch.Tensor, scale: float | None = None, dtype: torch.dtype | None = None) -> None:
    """``max |got - want| <= atol + rtol * scale`` with the default tolerance of ``dtype``."""
    tol = default_tolerance(dtype or got.dtype)
    if scale is None:
        scale = float(want.abs().max()) if want.numel() else 0.0
    err = float((got.to(torch.float64) - want.to(torch.float64)).abs().max()) if got.numel() else 0.0
    assert got.shape == want.shape, (got.shape, want.shape)
    assert err <= tol.bound(scale), f"max abs error {err:.3e} > {tol.bound(scale):.3e} (scale {scale:.3e})"


def _scale(g: SE3, x: torch.Tensor) -> float:
    """Magnitude of the outputs of the point action: |x| + |t|."""
    xs = float(x.abs().max()) if x.numel() else 0.0
    return 1.0 + xs + float(g.translation.abs().max()) * math.sqrt(3)


# ----------------------------------------------------------------------------------------------
# homomorphism, identity, inverse (all SE(3) representations)
# ----------------------------------------------------------------------------------------------


@given(se3_reps(), gst.se3_elements(), gst.se3_elements(), gst.tensors((5, 64)))
def test_homomorphism_apply(rep, g1, g2, xs):
    x = xs[:, : rep.dim]
    lhs = rep.apply(g1 @ g2, x)
    rhs = rep.apply(g1, rep.apply(g2, x))
    _close(lhs, rhs, scale=_scale(g1, x) + _scale(g2, x))


@given(se3_reps(), gst.se3_elements(batch_shape=(3,)), gst.se3_elements(batch_shape=(3,)))
def test_homomorphism_affine(rep, g1, g2):
    A12, b12 = rep.affine(g1 @ g2)
    A1, b1 = rep.affine(g1)
    A2, b2 = rep.affine(g2)
    assert A12.shape == (3, rep.dim, rep.dim) and b12.shape == (3, rep.dim)
    _close(A12, A1 @ A2, scale=1.0)
    _close(b12, (A1 @ b2.unsqueeze(-1)).squeeze(-1) + b1, scale=_scale(g1, b2) + _scale(g2, b2))


@given(se3_reps(), gst.se3_elements(batch_shape=gst.batch_shapes(max_dims=2, max_side=3)), gst.seeds(), gst.dtypes())
def test_affine_matches_apply(rep, g, seed, dtype):
    g = g.to(dtype=dtype)
    x = torch.randn(tuple(g.shape) + (rep.dim,), generator=torch.Generator().manual_seed(seed), dtype=dtype)
    A, b = rep.affine(g)
    assert A.dtype == dtype
    _close(rep.apply(g, x), (A @ x.unsqueeze(-1)).squeeze(-1) + b, scale=_scale(g, x))


@given(se3_reps(), gst.tensors((2, 3, 64)), gst.dtypes())
def test_identity(rep, xs, dtype):
    x = xs[..., : rep.dim].to(dtype)
    e = SE3.identity((), dtype=dtype)
    # exact for scalars, vectors and points; Wigner-D to round-off of its Clebsch-Gordan coefficients
    _close(rep.apply(e, x), x)
    _close(rep.apply_inverse(e, x), x)
    A, b = rep.affine(e)
    _close(A, torch.eye(rep.dim, dtype=dtype), scale=1.0)
    assert not b.any()
    if not any(isinstance(r, WignerDRep) for r in getattr(rep, "reps", (rep,))):
        assert torch.equal(rep.apply(e, x), x) and torch.equal(rep.apply_inverse(e, x), x)


@given(se3_reps(), gst.se3_elements(batch_shape=(4,)), gst.tensors((4, 64)))
def test_inverse(rep, g, xs):
    x = xs[:, : rep.dim]
    y = rep.apply(g, x)
    _close(rep.apply_inverse(g, y), x, scale=_scale(g, x))
    _close(rep.apply(g.inverse(), x), rep.apply_inverse(g, x), scale=_scale(g, x))
    _close(rep.apply(g, rep.apply_inverse(g, x)), x, scale=_scale(g, x))


@given(se3_reps(), gst.se3_elements(), gst.tensors((6, 64)))
def test_float32_matches_float64(rep, g, xs):
    x = xs[:, : rep.dim]
    want = rep.apply(g, x)
    got = rep.apply(g.to(dtype=torch.float32), x.to(torch.float32))
    assert got.dtype == torch.float32
    _close(got, want, scale=_scale(g, x), dtype=torch.float32)
    got_inv = rep.apply_inverse(g.to(dtype=torch.float32), want.to(torch.float32))
    # R^T (p - t): the float32 rounding of p and t (~eps |t|) carries over to the result
    _close(got_inv, x, scale=_scale(g, x), dtype=torch.float32)


@given(se3_reps(), gst.se3_elements(batch_shape=(2,)), gst.tensors((2, 3, 4, 64)))
def test_broadcasting(rep, g, xs):
    """g of shape (2,) acts on x of shape (2, 3, 4, dim) after unsqueezing; results match per element."""
    x = xs[..., : rep.dim]
    y = rep.apply(g.reshape(2, 1, 1), x)
    assert y.shape == x.shape
    for i in range(2):
        _close(y[i], rep.apply(g[i], x[i]), scale=_scale(g, x))
    # a single element broadcasts over everything
    y0 = rep.apply(g[0], x)
    _close(y0[1, 2], rep.apply(g[0], x[1, 2]), scale=_scale(g, x))
    # and x broadcasts over g's batch
    yb = rep.apply(g, x[0, 0, 0])
    assert yb.shape == (2, rep.dim)


@settings(max_examples=50)
@given(se3_reps())
def test_apply_is_equivariant_action(rep):
    """rho as a map (P, z) -> rho(P) z is equivariant: left-multiplying P acts by rho on the output."""
    gen = torch.Generator().manual_seed(rep.dim)
    P = SE3.random((3,), generator=gen, dtype=torch.float64, translation_scale=5.0)
    z = torch.randn(3, rep.dim, generator=gen, dtype=torch.float64)
    assert_equivariant(rep.apply, (P, z), ("poses", None), by_representation(rep), n_samples=2, g_shape=(3,),
                       translation_scale=100.0)  # fmt: skip


def test_gradients_finite_near_identity_and_pi():
    """apply is differentiable in x, R and t, with finite gradients at the identity and at pi."""
    rep = DirectSumRep([ScalarRep(2), VectorRep(2), PointRep(2), WignerDRep(2, 2), WignerDRep(3, 1)])
    for w in (torch.zeros(3), torch.tensor([1e-8, 0.0, 0.0]), torch.tensor([0.0, math.pi - 1e-9, 0.0])):
        w = w.to(torch.float64).requires_grad_(True)
        t = torch.randn(3, dtype=torch.float64, requires_grad=True)
        x = torch.randn(rep.dim, dtype=torch.float64, requires_grad=True)

        def f(w, t, x):
            return rep.apply(SE3.unchecked(so3_exp(w), t), x)

        assert torch.autograd.gradcheck(f, (w, t, x))
        y = f(w, t, x).square().sum()
        gw, gt, gx = torch.autograd.grad(y, (w, t, x))
        assert all(bool(torch.isfinite(v).all()) for v in (gw, gt, gx))


# ----------------------------------------------------------------------------------------------
# Wigner-D
# ----------------------------------------------------------------------------------------------


@given(st.integers(0, 6), gst.rotations(batch_shape=(3,)), gst.rotations(batch_shape=(3,)))
def test_wigner_orthogonal_homomorphism(l, R1, R2):
    D1, D2 = wigner_d(l, R1), wigner_d(l, R2)
    eye = torch.eye(2 * l + 1, dtype=torch.float64)
    _close(D1 @ D1.transpose(-1, -2), eye.expand_as(D1), scale=1.0)
    _close(torch.linalg.det(D1), torch.ones(3, dtype=torch.float64), scale=1.0)
    _close(wigner_d(l, R1 @ R2), D1 @ D2, scale=1.0)
    _close(wigner_d(l, R1.transpose(-1, -2)), D1.transpose(-1, -2), scale=1.0)


@given(gst.rotations(batch_shape=(4,), dtype=gst.dtypes()))
def test_wigner_l1_closed_form(R):
    """e3nn's degree-1 basis is (x, y, z): D^1(R) = R exactly; D^0 = 1."""
    assert torch.equal(wigner_d(1, R), R)
    assert torch.equal(wigner_d(0, R), torch.ones(4, 1, 1, dtype=R.dtype))
    assert wigner_d(3, R).dtype == R.dtype


@given(gst.rotations(batch_shape=(2,)), gst.tensors((2, 3)))
def test_wigner_l2_spherical_harmonics(R, v):
    """Y^2(R v) = D^2(R) Y^2(v) for e3nn's degree-2 spherical harmonics (explicit polynomials of x, y, z)."""
    from e3nn import o3

    with _default_dtype(torch.float64):
        y = o3.spherical_harmonics(2, v, normalize=False)  # polynomials of (x, y, z) of degree 2
        y_rot = o3.spherical_harmonics(2, (R @ v.unsqueeze(-1)).squeeze(-1), normalize=False)
    _close(y_rot, (wigner_d(2, R) @ y.unsqueeze(-1)).squeeze(-1), scale=float(v.square().sum(-1).max()) + 1.0)


@contextlib.contextmanager
def _default_dtype(dtype: torch.dtype):
    """Temporarily set torch's default dtype (restored even on failure)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


@settings(max_examples=25)  # an oracle cross-check (e3nn is slow); the tight check below covers 64 rotations per l
@given(st.integers(0, 5), gst.rotations(batch_shape=(3,)))
def test_wigner_matches_e3nn(l, R):
    """Same matrices as e3nn's ``Irrep(l, (-1)**l).D_from_matrix``, for every kind of rotation.

    e3nn goes through Euler angles (YXY), which lose precision near their gimbal lock (rotations
    near the identity, angles ~1e-8 lost), and builds its generators in torch's default dtype
    (float32: ~1e-6). A basis mismatch would show as O(1) differences.
    """
    from e3nn import o3

    ours = wigner_d(l, R)
    with _default_dtype(torch.float64):
        theirs = o3.Irrep(l, (-1) ** l).D_from_matrix(R)
    assert float((ours - theirs).abs().max()) < 1e-6
    theirs32 = o3.Irrep(l, (-1) ** l).D_from_matrix(R)  # default dtype float32 generators
    assert float((ours - theirs32).abs().max()) < 1e-5


@pytest.mark.parametrize("l", range(7))
def test_wigner_matches_e3nn_tightly(l):
    """Away from the Euler-angle singularities and with float64 generators e3nn agrees to round-off."""
    from e3nn import o3

    R = SE3.random((64,), generator=torch.Generator().manual_seed(l), dtype=torch.float64).rotation
    with _default_dtype(torch.float64):
        theirs = o3.Irrep(l, (-1) ** l).D_from_matrix(R)
    _close(wigner_d(l, R), theirs, scale=1.0)


def test_wigner_finite_gradients_at_identity():
    """e3nn's Euler-angle route has NaN gradients at the identity; ours are finite and correct."""
    for l in (2, 3, 4):
        w = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda w: wigner_d(l, so3_exp(w)), (w,))
        w = torch.tensor([0.0, 0.0, math.pi - 1e-7], dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda w: wigner_d(l, so3_exp(w)), (w,))


# escnn: an independent implementation (different real basis: (y, z, x) for l = 1)

# imported lazily: escnn takes seconds to import
needs_escnn = pytest.mark.skipif(importlib.util.find_spec("escnn") is None, reason="escnn (test extra) is not installed")

_P_XYZ_TO_YZX = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _escnn_irrep(l: int, R: np.ndarray) -> np.ndarray:
    import escnn.group as escnn_group

    G = escnn_group.so3_group()
    return np.asarray(G.irrep(l)(G.element(R, param="MAT")), dtype=np.float64)


@functools.lru_cache(maxsize=None)
def _intertwiner(l: int) -> np.ndarray:
    """The orthogonal Q with Q D_escnn(R) Q^T = D_geotok(R), solved from random rotations.

    By Schur's lemma the intertwiners of two equivalent irreducible representations form a
    one-dimensional space, so Q is unique up to sign; it must come out orthogonal.
    """
    d = 2 * l + 1
    Rs = SE3.random((6,), generator=torch.Generator().manual_seed(1234 + l), dtype=torch.float64).rotation
    rows = []
    for R in Rs:
        Dg = wigner_d(l, R).numpy()
        De = _escnn_irrep(l, R.numpy())
        # Q De - Dg Q = 0  <=>  (De^T kron I - I kron Dg) vec(Q) = 0   (column-major vec)
        rows.append(np.kron(De.T, np.eye(d)) - np.kron(np.eye(d), Dg))
    _, s, vt = np.linalg.svd(np.concatenate(rows, axis=0))
    assert s[-1] < 1e-10 and s[-2] > 1e-3, f"intertwiner space of degree {l} is not one-dimensional: {s[-3:]}"
    Q = vt[-1].reshape(d, d, order="F")
    Q = Q * math.sqrt(d) / np.linalg.norm(Q)
    np.testing.assert_allclose(Q @ Q.T, np.eye(d), atol=1e-10)
    return Q


@needs_escnn
def test_escnn_l1_is_the_yzx_permutation():
    """escnn's degree-1 irrep is the standard (y, z, x) order: D_escnn(R) = P R P^T."""
    Q = _intertwiner(1)
    assert np.allclose(np.abs(Q), _P_XYZ_TO_YZX.T, atol=1e-10)  # Q = +-P^T: a signed permutation


@needs_escnn
@settings(max_examples=50)
@given(st.sampled_from([1, 2, 3]), gst.rotations())
def test_wigner_matches_escnn(l, R):
    """Same character as escnn's irreps, and the same matrices up to the fixed change of basis.

    escnn converts the matrix to its own parametrization, which costs it up to ~2e-7 for rotations
    within ~1e-7 rad of the identity (measured: 1.6e-7 at l = 2); a wrong basis would show as O(1)
    differences, so 1e-6 still tells them apart.
    """
    De = _escnn_irrep(l, R.numpy())
    Dg = wigner_d(l, R).numpy()
    np.testing.assert_allclose(np.trace(Dg), np.trace(De), rtol=0, atol=1e-6)
    Q = _intertwiner(l)
    np.testing.assert_allclose(Q @ De @ Q.T, Dg, rtol=0, atol=1e-6)
    if l == 1:
        np.testing.assert_allclose(De, _P_XYZ_TO_YZX @ R.numpy() @ _P_XYZ_TO_YZX.T, rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# SO(2)
# ----------------------------------------------------------------------------------------------

frequencies = st.lists(st.floats(-4.0, 4.0, allow_nan=False), min_size=0, max_size=5)
angles = st.floats(-10.0, 10.0, allow_nan=False)


@given(frequencies, st.lists(angles, min_size=3, max_size=3), st.lists(angles, min_size=3, max_size=3), gst.seeds())
def test_so2_homomorphism(freqs, a, b, seed):
    rep = SO2Rep(freqs)
    a, b = torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64)
    x = torch.randn(3, rep.dim, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    sc = 1.0 + (float(x.abs().max()) if x.numel() else 0.0)
    _close(rep.apply(a + b, x), rep.apply(a, rep.apply(b, x)), scale=sc)
    _close(rep.apply_inverse(a, rep.apply(a, x)), x, scale=sc)
    _close(rep.apply(-a, x), rep.apply_inverse(a, x), scale=sc)
    A, bb = rep.affine(a + b)
    Aa, _ = rep.affine(a)
    Ab, _ = rep.affine(b)
    _close(A, Aa @ Ab, scale=1.0)
    assert not bb.any()
    _close((Aa @ x.unsqueeze(-1)).squeeze(-1), rep.apply(a, x), scale=sc)
    # orthogonal, norm-preserving
    _close(Aa @ Aa.transpose(-1, -2), torch.eye(rep.dim, dtype=torch.float64).expand_as(Aa), scale=1.0)


def test_so2_closed_form_and_layout():
    rep = SO2Rep([1.0, 3.0])
    theta = torch.tensor(0.3, dtype=torch.float64)
    x = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    y = rep.apply(theta, x)
    expected = torch.tensor([math.cos(0.3), math.sin(0.3), -math.sin(0.9), math.cos(0.9)], dtype=torch.float64)
    torch.testing.assert_close(y, expected)
    # integer frequencies: a representation of SO(2) (period 2 pi)
    torch.testing.assert_close(rep.apply(theta + 2 * math.pi, x), y)
    # python numbers are accepted as angles; float32 works
    torch.testing.assert_close(rep.apply(0.3, x.float()), expected.float())
    assert rep.group == "SO(2)" and rep.dim == 4
    assert SO2Rep(torch.tensor([1.0, 3.0])) == rep


@given(gst.dtypes(), gst.seeds())
def test_so2_broadcast_and_dtype(dtype, seed):
    rep = SO2Rep([0.5, 1.0, 2.0])
    gen = torch.Generator().manual_seed(seed)
    theta = torch.rand(4, 1, generator=gen, dtype=torch.float64) * 6
    x = torch.randn(4, 7, rep.dim, generator=gen, dtype=torch.float64)
    y = rep.apply(theta.to(dtype), x.to(dtype))
    assert y.shape == (4, 7, rep.dim) and y.dtype == dtype
    want = rep.apply(theta, x)
    _close(y, want, scale=1.0 + float(x.abs().max()), dtype=dtype)
    # norms of each pair are preserved
    pairs = y.reshape(4, 7, 3, 2).to(torch.float64).norm(dim=-1)
    _close(pairs, x.reshape(4, 7, 3, 2).norm(dim=-1), scale=1.0, dtype=dtype)


def test_so2_errors():
    with pytest.raises(TypeError, match="angle tensor"):
        SO2Rep([1.0]).apply(SE3.identity(), torch.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        SO2Rep([float("nan")])
    with pytest.raises(ValueError, match="one-dimensional"):
        SO2Rep(torch.ones(2, 2))
    with pytest.raises(TypeError, match="frequencies"):
        SO2Rep(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 4\)"):
        SO2Rep([1.0, 2.0]).apply(torch.zeros(()), torch.zeros(3))
    with pytest.raises(ValueError, match="does not broadcast"):
        SO2Rep([1.0]).apply(torch.zeros(3), torch.zeros(4, 2))


# ----------------------------------------------------------------------------------------------
# direct sums and scalars
# ----------------------------------------------------------------------------------------------


@given(st.lists(simple_reps(), min_size=1, max_size=4), gst.se3_elements(batch_shape=(2,)), gst.tensors((2, 80)))
def test_direct_sum_slicing(reps, g, xs):
    rep = DirectSumRep(reps)
    x = xs[:, : rep.dim]
    assert rep.dim == sum(r.dim for r in reps)
    assert [sl.stop - sl.start for sl in rep.slices] == [r.dim for r in reps]
    y = rep.apply(g, x)
    for r, sl in zip(rep.reps, rep.slices):
        torch.testing.assert_close(y[:, sl], r.apply(g, x[:, sl]), atol=0, rtol=0)
    A, _ = rep.affine(g)
    for i, (r, sl) in enumerate(zip(rep.reps, rep.slices)):
        Ai, _ = r.affine(g)
        torch.testing.assert_close(A[:, sl, sl], Ai.expand(2, r.dim, r.dim))
        for sl2 in rep.slices[i + 1 :]:
            assert not A[:, sl, sl2].any() and not A[:, sl2, sl].any()


def test_direct_sum_structure():
    s = DirectSumRep([ScalarRep(2), DirectSumRep([VectorRep(1), PointRep(1)])])
    assert s.reps == (ScalarRep(2), VectorRep(1), PointRep(1))
    assert s.slices == (slice(0, 2), slice(2, 5), slice(5, 8))
    assert ScalarRep(2) + VectorRep(1) + PointRep(1) == s
    assert s.group == "SE(3)" and not s.is_linear
    assert DirectSumRep([ScalarRep(1), VectorRep(1)]).is_linear
    assert DirectSumRep([ScalarRep(3), SO2Rep([1.0])]).group == "SO(2)"
    assert DirectSumRep([]).dim == 0 and DirectSumRep([]).group is None
    with pytest.raises(ValueError, match="different groups"):
        DirectSumRep([VectorRep(1), SO2Rep([1.0])])
    with pytest.raises(TypeError, match=r"reps\[1\]"):
        DirectSumRep([VectorRep(1), "1v"])  # type: ignore[list-item]
    # SO(2) with scalars: the scalar part is left alone
    mixed = DirectSumRep([ScalarRep(1), SO2Rep([2.0])])
    y = mixed.apply(torch.tensor(0.5), torch.tensor([7.0, 1.0, 0.0]))
    torch.testing.assert_close(y, torch.tensor([7.0, math.cos(1.0), math.sin(1.0)]))


def test_empty_reps():
    g = SE3.random((3,), dtype=torch.float64)
    for rep in (ScalarRep(0), VectorRep(0), PointRep(0), WignerDRep(2, 0), DirectSumRep([])):
        y = rep.apply(g, torch.zeros(3, 0, dtype=torch.float64))
        assert y.shape == (3, 0)
        A, b = rep.affine(g)
        assert A.shape == (3, 0, 0) and b.shape == (3, 0)


def test_scalar_rep_accepts_any_group():
    x = torch.randn(4, 3)
    assert ScalarRep(3).apply(torch.zeros(4), x) is x
    assert ScalarRep(3).apply(SE3.identity((4,)), x) is x
    assert ScalarRep(3).apply(SE3.identity((2, 4)), x).shape == (2, 4, 3)
    assert ScalarRep(3).group is None


# ----------------------------------------------------------------------------------------------
# bad inputs
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rep", [ScalarRep(2), VectorRep(2), PointRep(2), WignerDRep(2, 1), DirectSumRep([VectorRep(1), PointRep(1)])])
def test_bad_inputs(rep):
    g = SE3.identity((3,), dtype=torch.float64)
    with pytest.raises(ValueError, match=rf"x: expected shape \(\.\.\., {rep.dim}\)"):
        rep.apply(g, torch.zeros(3, rep.dim + 1, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"x: expected shape"):
        rep.apply_inverse(g, torch.zeros((), dtype=torch.float64))
    with pytest.raises(TypeError, match="floating-point"):
        rep.apply(g, torch.zeros(3, rep.dim, dtype=torch.long))
    with pytest.raises(TypeError, match="torch.Tensor"):
        rep.apply(g, [0.0] * rep.dim)
    with pytest.raises(ValueError, match="does not broadcast"):
        rep.apply(g, torch.zeros(4, rep.dim, dtype=torch.float64))
    if not isinstance(rep, ScalarRep):
        with pytest.raises(TypeError, match="g: expected a geotok.groups.SE3"):
            rep.apply(torch.eye(3), torch.zeros(rep.dim))


def test_constructor_errors():
    with pytest.raises(ValueError, match="n: expected a non-negative int, got -1"):
        VectorRep(-1)
    with pytest.raises(TypeError, match="n: expected an int, got float 1.5"):
        PointRep(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="l: expected a non-negative int"):
        WignerDRep(-1)
    with pytest.raises(ValueError, match="l: expected a non-negative int"):
        wigner_d(-2, torch.eye(3))
    with pytest.raises(ValueError, match="rotation: expected shape"):
        wigner_d(2, torch.eye(4))
    with pytest.raises(TypeError, match="rotation: expected a floating-point"):
        wigner_d(2, torch.eye(3, dtype=torch.long))


def test_reps_are_values():
    assert VectorRep(3) == VectorRep(3) and hash(PointRep(2)) == hash(PointRep(2))
    assert WignerDRep(2, 3).dim == 15 and PointRep(2).dim == 6 and ScalarRep(5).dim == 5
    assert len({VectorRep(1), VectorRep(1), PointRep(1)}) == 2
    assert PointRep(1).is_linear is False and VectorRep(1).is_linear
