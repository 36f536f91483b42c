"""Gradient checks (float64) and numerical accuracy of the SO(3)/SE(3) maps at the identity and near pi."""

from __future__ import annotations

import math

import pytest
import torch
from torch.autograd import gradcheck

mpmath = pytest.importorskip("mpmath")

from geotok.groups import SE3, so3
from geotok.groups.so3 import _sinc, _t_minus_sin_over_t3, _vinv_coeff

F64 = torch.float64
AXIS = torch.nn.functional.normalize(torch.tensor([0.3, -0.5, 0.8], dtype=F64), dim=0)
# identity, tiny, the series/exact switch points, generic, and within 1e-6 of pi
ANGLES = [0.0, 1e-9, 1e-4, 0.01, 0.3, 1.0, 2.0, math.pi - 1e-3, math.pi - 1e-6]


def leaf(x: torch.Tensor) -> torch.Tensor:
    return x.detach().clone().requires_grad_(True)


@pytest.mark.parametrize("angle", ANGLES)
def test_gradcheck_so3_exp_log(angle):
    w = leaf(AXIS * angle)
    assert gradcheck(so3.so3_exp, (w,))
    assert gradcheck(lambda w: so3.so3_log(so3.so3_exp(w)), (w,))
    # so3_log with respect to the matrix entries (perturbations leave SO(3): checks the formula itself)
    R = leaf(so3.so3_exp(AXIS * angle))
    assert gradcheck(so3.so3_log, (R,))


@pytest.mark.parametrize("angle", ANGLES)
def test_gradcheck_se3_exp_log(angle):
    xi = leaf(torch.cat([torch.tensor([0.4, -1.2, 2.0], dtype=F64), AXIS * angle]))
    assert gradcheck(lambda x: SE3.exp(x).as_matrix(), (xi,))
    assert gradcheck(lambda x: SE3.exp(x).log(), (xi,))
    R, t = leaf(so3.so3_exp(AXIS * angle)), leaf(torch.tensor([1.0, 2.0, -3.0], dtype=F64))
    assert gradcheck(lambda R, t: SE3.unchecked(R, t).log(), (R, t))


@pytest.mark.parametrize("angle", ANGLES + [math.pi])
def test_gradcheck_quaternion_conversions(angle):
    R = leaf(so3.so3_exp(AXIS * angle))
    if angle < math.pi:  # at exactly pi the representative (sign) is discontinuous
        assert gradcheck(so3.matrix_to_quat_wxyz, (R,))
        assert gradcheck(so3.matrix_to_quat_xyzw, (R,))
    q = leaf(so3.rotvec_to_quat_wxyz(AXIS * angle))
    assert gradcheck(so3.quat_wxyz_to_matrix, (q,))
    assert gradcheck(lambda q: so3.quat_xyzw_to_matrix(q, validate=False), (q,))
    assert gradcheck(so3.rotvec_to_quat_wxyz, (leaf(AXIS * angle),))


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.7, math.pi - 1e-6, math.pi])
def test_gradients_finite_at_singular_points(angle):
    """No NaN from either branch of a torch.where, at exactly 0 and exactly pi."""
    R = leaf(so3.so3_exp(AXIS * angle))
    t = leaf(torch.tensor([1.0, 2.0, 3.0], dtype=F64))
    outs = [
        so3.so3_log(R).sum(),
        SE3.unchecked(R, t).log().sum(),
        so3.matrix_to_quat_wxyz(R).sum(),
        so3.geodesic_angle(R, torch.eye(3, dtype=F64)),
        so3.matrix_to_euler(R, "xyz").sum(),
        so3.project_to_so3(R).sum(),
        so3.slerp(torch.eye(3, dtype=F64), R, 0.3).sum(),
    ]
    for out in outs:
        gR, gt = torch.autograd.grad(out, (R, t), allow_unused=True)
        assert torch.isfinite(gR).all()
        assert gt is None or torch.isfinite(gt).all()
    w = leaf(AXIS * angle)
    for out in [so3.so3_exp(w).sum(), SE3.exp(torch.cat([t, w])).as_matrix().sum(), so3.rotvec_to_quat_wxyz(w).sum()]:
        (g,) = torch.autograd.grad(out, (w,))
        assert torch.isfinite(g).all()


@pytest.mark.parametrize("seq", ["xyz", "zxz", "XYX", "ZYX"])
def test_euler_gradients_finite_in_gimbal_lock(seq):
    for R in [torch.eye(3, dtype=F64), so3.euler_to_matrix(torch.tensor([0.3, math.pi / 2, 0.2], dtype=F64), seq)]:
        R = leaf(R)
        (g,) = torch.autograd.grad(so3.matrix_to_euler(R, seq).sum(), (R,))
        assert torch.isfinite(g).all()


def test_gradients_finite_float32():
    for angle in [0.0, 1e-4, 0.5, 0.9, 1.1, math.pi - 1e-3]:
        w = leaf((AXIS * angle).float())
        xi = torch.cat([torch.ones(3), w])
        out = SE3.exp(xi).log().sum() + so3.so3_log(so3.so3_exp(w)).sum()
        (g,) = torch.autograd.grad(out, (w,))
        assert torch.isfinite(g).all()


def test_gradcheck_other_maps():
    gen = torch.Generator().manual_seed(0)
    assert gradcheck(so3.rot6d_to_matrix, (leaf(torch.randn(4, 6, generator=gen, dtype=F64)),))
    assert gradcheck(lambda e: so3.euler_to_matrix(e, "ZYX"), (leaf(torch.randn(4, 3, generator=gen, dtype=F64)),))
    R0, R1 = so3.random_rotation((2, 3), generator=gen, dtype=F64).unbind(0)
    assert gradcheck(so3.geodesic_angle, (leaf(R0), leaf(R1)))
    assert gradcheck(lambda a, b, t: so3.slerp(a, b, t), (leaf(R0), leaf(R1), leaf(torch.rand(3, generator=gen, dtype=F64))))
    assert gradcheck(lambda R: so3.matrix_to_euler(R, "XYZ"), (leaf(R0),))
    # projection: at rotations (repeated singular values, where an SVD backward is singular),
    # near rotations and for generic matrices
    assert gradcheck(so3.project_to_so3, (leaf(R0),))
    assert gradcheck(so3.project_to_so3, (leaf(R0 + 0.1 * torch.randn(3, 3, 3, generator=gen, dtype=F64)),))
    assert gradcheck(so3.project_to_so3, (leaf(torch.randn(3, 3, 3, generator=gen, dtype=F64)),))
    g = SE3.random((3,), generator=gen, dtype=F64)
    x = torch.randn(3, 3, generator=gen, dtype=F64)
    assert gradcheck(lambda R, t, x: SE3.unchecked(R, t).transform_points(x), (leaf(g.rotation), leaf(g.translation), leaf(x)))
    assert gradcheck(
        lambda R, t: (SE3.unchecked(R, t) @ SE3.unchecked(R, t).inverse()).as_matrix(), (leaf(g.rotation), leaf(g.translation))
    )


def _mp(fn, theta: float) -> float:
    with mpmath.workdps(50):
        return float(fn(mpmath.mpf(theta)))


@pytest.mark.parametrize(
    "ours, ref",
    [
        (_sinc, lambda t: mpmath.sin(t) / t),
        (_t_minus_sin_over_t3, lambda t: (t - mpmath.sin(t)) / t**3),
        (_vinv_coeff, lambda t: (1 - (t / 2) * mpmath.cot(t / 2)) / t**2),
    ],
)
def test_series_coefficients_accurate(ours, ref):
    """The Taylor/exact switch keeps the cancellation-prone coefficients accurate in both dtypes."""
    thetas = [1e-8, 1e-4, 1e-2, 0.05, 0.1, 0.2999, 0.3, 0.3001, 0.5, 0.9999, 1.0, 1.0001, 2.0, 3.0, math.pi - 1e-6, math.pi]
    for dtype, rtol in [(F64, 2e-14), (torch.float32, 2e-6)]:
        th = torch.tensor(thetas, dtype=dtype)
        got = ours(th * th).double()
        want = torch.tensor([_mp(ref, float(t)) for t in th.double()], dtype=F64)
        assert torch.allclose(got, want, rtol=rtol, atol=0), (dtype, (got - want).abs() / want.abs())


@pytest.mark.parametrize("delta", [1e-6, 1e-8])
def test_log_accuracy_near_pi_and_identity(delta):
    gen = torch.Generator().manual_seed(4)
    axis = torch.nn.functional.normalize(torch.randn(256, 3, generator=gen, dtype=F64), dim=-1)
    for angle, atol in [(math.pi - delta, 1e-9), (delta, 1e-20)]:
        w = axis * angle
        assert (so3.so3_log(so3.so3_exp(w)) - w).abs().max() < max(atol, 1e-15 * angle * 10)


@pytest.mark.parametrize("delta", [0.0, 1e-8, 1e-7, 1e-6, 1e-4, 1e-2])
def test_float32_accuracy_near_pi(delta):
    """The documented float32 accuracy (so3_log's docstring): about 1e-6 absolute at every angle; within
    ~1e-7 of pi (float32 cannot tell the angle from pi) the axis may come back with either sign."""
    gen = torch.Generator().manual_seed(5)
    axis = torch.nn.functional.normalize(torch.randn(512, 3, generator=gen, dtype=F64), dim=-1)
    w = (axis * (math.pi - delta)).float()
    R = so3.so3_exp(w)
    assert R.dtype == torch.float32
    torch.testing.assert_close(R.double(), so3.so3_exp(w.double()), atol=1e-6, rtol=0)
    w2 = so3.so3_log(R)
    err = (w2 - w).double().norm(dim=-1)
    if delta < 1e-6:
        err = torch.minimum(err, (w2 + w).double().norm(dim=-1))
    assert float(err.max()) < 2e-6
    torch.testing.assert_close(so3.so3_exp(w2).double(), R.double(), atol=2e-6, rtol=0)
    # SE(3): translations of 100 keep ~1e-6 relative accuracy
    t = (torch.randn(512, 3, generator=gen, dtype=F64) * 100).float()
    g = SE3.unchecked(R, t)
    back = SE3.exp(g.log())
    torch.testing.assert_close(back.rotation.double(), R.double(), atol=2e-6, rtol=0)
    assert float((back.translation - t).abs().max()) < 2e-6 * float(t.abs().max())
