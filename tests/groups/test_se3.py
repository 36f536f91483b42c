"""Properties of geotok.groups.SE3: group axioms, actions, conversions, exp/log, shapes, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geotok.groups import SE3, so3
from geotok.testing import strategies as gst

F64 = torch.float64


def tol(*gs: SE3, rel: float = 1e-12) -> float:
    """Absolute tolerance for translations: relative to the largest translation involved."""
    scale = max([1.0] + [float(g.translation.abs().max()) for g in gs if g.numel()])
    return rel * scale


def assert_se3_close(a: SE3, b: SE3, atol_t: float, atol_r: float = 1e-12) -> None:
    assert tuple(a.shape) == tuple(b.shape)
    assert torch.allclose(a.rotation, b.rotation, atol=atol_r, rtol=0)
    assert torch.allclose(a.translation, b.translation, atol=atol_t, rtol=0)


shapes = gst.batch_shapes(max_dims=2, max_side=3)


@st.composite
def se3_triples(draw):
    shape = draw(shapes)
    return tuple(draw(gst.se3_elements(batch_shape=shape)) for _ in range(3))


# ------------------------------------------------------------------------------------------------
# group axioms
# ------------------------------------------------------------------------------------------------


@given(se3_triples())
def test_associativity(abc):
    a, b, c = abc
    assert_se3_close((a @ b) @ c, a @ (b @ c), atol_t=tol(a, b, c, rel=1e-11))


@given(gst.se3_elements(batch_shape=shapes))
def test_identity_and_inverse(g):
    e = SE3.identity(g.shape, dtype=F64)
    assert_se3_close(e @ g, g, 0.0, 0.0)
    assert_se3_close(g @ e, g, 0.0, 0.0)
    assert_se3_close(g @ g.inverse(), e, atol_t=tol(g), atol_r=1e-14)
    assert_se3_close(g.inverse() @ g, e, atol_t=tol(g), atol_r=1e-14)
    assert_se3_close(g.inverse().inverse(), g, atol_t=tol(g, rel=1e-14), atol_r=0.0)


@given(se3_triples(), gst.tensors((5, 3)))
def test_composition_is_function_composition(abc, x):
    a, b, _ = abc
    x = x.reshape((5,) + (1,) * a.ndim + (3,))
    lhs = (a @ b).transform_points(x)
    rhs = a.transform_points(b.transform_points(x))
    assert torch.allclose(lhs, rhs, atol=tol(a, b, rel=1e-11))
    assert torch.allclose(a.inverse().transform_points(a.transform_points(x)), x.expand_as(lhs), atol=tol(a, rel=1e-11))


@given(se3_triples())
def test_relative_to(abc):
    a, b, _ = abc
    rel = b.relative_to(a)
    assert_se3_close(rel, a.inverse() @ b, 0.0, 0.0)
    assert_se3_close(a @ rel, b, atol_t=tol(a, b, rel=1e-11))


# ------------------------------------------------------------------------------------------------
# actions and matrices
# ------------------------------------------------------------------------------------------------


@given(gst.se3_elements(batch_shape=(4,)), gst.tensors((4, 3)))
def test_actions_match_homogeneous_matrix(g, x):
    T = g.as_matrix()
    assert T.shape == (4, 4, 4)
    assert torch.equal(T[..., 3, :], torch.tensor([0.0, 0, 0, 1], dtype=F64).expand(4, 4))
    xh = torch.cat([x, torch.ones(4, 1, dtype=F64)], dim=-1)
    assert torch.allclose(g.transform_points(x), (T @ xh.unsqueeze(-1)).squeeze(-1)[..., :3], atol=tol(g))
    vh = torch.cat([x, torch.zeros(4, 1, dtype=F64)], dim=-1)
    assert torch.allclose(g.transform_vectors(x), (T @ vh.unsqueeze(-1)).squeeze(-1)[..., :3], atol=1e-13)
    assert torch.allclose((g @ g).as_matrix(), T @ T, atol=tol(g, rel=1e-11))
    assert torch.allclose(g.inverse().as_matrix() @ T, torch.eye(4, dtype=F64).expand(4, 4, 4), atol=tol(g, rel=1e-12))


@given(gst.se3_elements(batch_shape=shapes))
def test_matrix_round_trip(g):
    h = SE3.from_matrix(g.as_matrix())
    assert_se3_close(h, g, 0.0, 0.0)


@given(gst.se3_elements(batch_shape=shapes))
def test_pos_quat_round_trips(g):
    p, q = g.to_pos_quat_wxyz()
    assert torch.all(q[..., 0] >= 0)
    assert_se3_close(SE3.from_pos_quat_wxyz(p, q), g, 0.0, 1e-14)
    p, q = g.to_pos_quat_xyzw()
    assert torch.all(q[..., 3] >= 0)
    assert_se3_close(SE3.from_pos_quat_xyzw(p, q), g, 0.0, 1e-14)
    if g.numel():
        ref = Rotation.from_quat(q.reshape(-1, 4).numpy()).as_matrix()
        np.testing.assert_allclose(g.rotation.reshape(-1, 3, 3).numpy(), ref, atol=1e-14)


@given(gst.se3_elements(batch_shape=shapes))
def test_pos_rotvec_round_trip(g):
    p, w = g.to_pos_rotvec()
    assert torch.all(torch.linalg.vector_norm(w, dim=-1) <= math.pi + 1e-12)
    assert_se3_close(SE3.from_pos_rotvec(p, w), g, 0.0, 1e-13)


# ------------------------------------------------------------------------------------------------
# exp / log
# ------------------------------------------------------------------------------------------------


def twist_matrix(xi: torch.Tensor) -> torch.Tensor:
    T = torch.zeros(xi.shape[:-1] + (4, 4), dtype=xi.dtype)
    T[..., :3, :3] = so3.so3_hat(xi[..., 3:])
    T[..., :3, 3] = xi[..., :3]
    return T


@given(gst.se3_elements(batch_shape=shapes))
def test_exp_log_round_trip(g):
    xi = g.log()
    assert xi.shape == tuple(g.shape) + (6,)
    assert torch.all(torch.linalg.vector_norm(xi[..., 3:], dim=-1) <= math.pi + 1e-12)
    assert_se3_close(SE3.exp(xi), g, atol_t=tol(g, rel=1e-11), atol_r=1e-13)


@given(gst.tensors((6, 3), scale=3.0), gst.tensors((6, 3)), st.sampled_from([1.0, 1e-3, 1e-8, 0.0]))
def test_log_exp_round_trip(v, omega, shrink):
    omega = omega * shrink
    n = torch.linalg.vector_norm(omega, dim=-1, keepdim=True)
    omega = torch.where(n > math.pi - 1e-6, omega / n * (math.pi - 1e-6), omega)  # the log is unique below pi
    xi = torch.cat([v, omega], dim=-1)
    assert torch.allclose(SE3.exp(xi).log(), xi, atol=1e-9 if shrink == 1.0 else 1e-12)


@given(gst.tensors((8, 6), scale=2.0))
def test_exp_matches_matrix_exponential(xi):
    ref = torch.linalg.matrix_exp(twist_matrix(xi))
    assert torch.allclose(SE3.exp(xi).as_matrix(), ref, atol=1e-12)


@pytest.mark.parametrize("delta", [0.0, 1e-9, 1e-6])
def test_log_near_pi(delta):
    gen = torch.Generator().manual_seed(2)
    axis = torch.nn.functional.normalize(torch.randn(32, 3, generator=gen, dtype=F64), dim=-1)
    R = so3.so3_exp(axis * (math.pi - delta))
    t = torch.randn(32, 3, generator=gen, dtype=F64) * 10
    g = SE3(R, t)
    assert_se3_close(SE3.exp(g.log()), g, atol_t=1e-11, atol_r=1e-14)


def test_twist_order_is_v_omega():
    xi = torch.tensor([1.0, 2.0, 3.0, 0.0, 0.0, 0.0], dtype=F64)
    g = SE3.exp(xi)
    assert torch.equal(g.rotation, torch.eye(3, dtype=F64))
    assert torch.allclose(g.translation, xi[:3])
    g = SE3.exp(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2], dtype=F64))
    assert torch.allclose(g.transform_points(torch.tensor([1.0, 0, 0], dtype=F64)), torch.tensor([0.0, 1, 0], dtype=F64), atol=1e-15)


# ------------------------------------------------------------------------------------------------
# interpolation
# ------------------------------------------------------------------------------------------------


@given(gst.se3_elements(batch_shape=(3,)), gst.se3_elements(batch_shape=(3,)), st.floats(0, 1))
def test_interpolate(a, b, t):
    assert_se3_close(a.interpolate(b, 0.0), a, 0.0, 1e-14)
    assert_se3_close(a.interpolate(b, 1.0), b, atol_t=tol(a, b, rel=1e-14), atol_r=1e-12)
    m = a.interpolate(b, t)
    assert torch.allclose(m.translation, a.translation + t * (b.translation - a.translation), atol=tol(a, b, rel=1e-14))
    assert torch.allclose(m.rotation, so3.slerp(a.rotation, b.rotation, t))


# ------------------------------------------------------------------------------------------------
# broadcasting, indexing, shape helpers
# ------------------------------------------------------------------------------------------------


def test_broadcasting():
    gen = torch.Generator().manual_seed(0)
    a = SE3.random((4, 1), generator=gen, dtype=F64)
    b = SE3.random((1, 5), generator=gen, dtype=F64)
    c = a @ b
    assert c.shape == (4, 5)
    assert_se3_close(c[2, 3], a[2, 0] @ b[0, 3], 1e-14, 1e-15)
    x = torch.randn(4, 5, 3, dtype=F64)
    y = a.transform_points(x)
    assert y.shape == (4, 5, 3)
    assert torch.allclose(y[1, 2], a[1, 0].transform_points(x[1, 2]))
    assert SE3.random((), dtype=F64).transform_points(x).shape == (4, 5, 3)
    # constructor broadcasting: one rotation, many translations
    g = SE3(torch.eye(3, dtype=F64), torch.randn(6, 3, dtype=F64))
    assert g.shape == (6,) and g.rotation.shape == (6, 3, 3)
    with pytest.raises(ValueError, match="do not broadcast"):
        SE3(torch.eye(3, dtype=F64).expand(2, 3, 3), torch.zeros(3, 3, dtype=F64))


@st.composite
def broadcast_pair(draw):
    """Two batch shapes that broadcast (right-aligned), and their broadcast shape."""
    out = draw(gst.batch_shapes(max_dims=3, max_side=3))

    def sub():
        drop = draw(st.integers(0, len(out)))
        return tuple(1 if draw(st.booleans()) else s for s in out[drop:])

    a, b = sub(), sub()
    return a, b, torch.broadcast_shapes(a, b)


@given(broadcast_pair(), st.integers(0, 2**31 - 1))
def test_transform_broadcasting_matches_reference(shapes, seed):
    """Every right-aligned broadcast of pose and point shapes, including the merged fast path."""
    pose_shape, point_shape, out = shapes
    gen = torch.Generator().manual_seed(seed)
    g = SE3.random(pose_shape, generator=gen, dtype=F64)
    h = SE3.random(point_shape, generator=gen, dtype=F64)
    x = torch.randn(point_shape + (3,), generator=gen, dtype=F64)
    R, t = g.rotation.expand(out + (3, 3)), g.translation.expand(out + (3,))
    ref = torch.einsum("...ij,...j->...i", R, x.expand(out + (3,)))
    torch.testing.assert_close(g.transform_vectors(x), ref, atol=1e-14, rtol=0)
    torch.testing.assert_close(g.transform_points(x), ref + t, atol=1e-14, rtol=0)
    gh = g @ h
    assert gh.shape == out
    torch.testing.assert_close(gh.translation, torch.einsum("...ij,...j->...i", R, h.translation.expand(out + (3,))) + t,
                               atol=1e-14, rtol=0)
    torch.testing.assert_close(g.inverse().transform_points(g.transform_points(x)), x.expand(out + (3,)), atol=1e-13, rtol=0)


def test_one_pose_for_many_points():
    """Pose (B,) with points (B, N, 3): broadcasting is right-aligned, so unsqueeze the pose."""
    gen = torch.Generator().manual_seed(4)
    g = SE3.random((2,), generator=gen, dtype=F64)
    x = torch.randn(2, 5, 3, generator=gen, dtype=F64)
    y = g.unsqueeze(-1).transform_points(x)
    assert y.shape == (2, 5, 3)
    for b in range(2):
        torch.testing.assert_close(y[b], g[b].transform_points(x[b]))
    with pytest.raises(ValueError, match=r"points of shape \(2, 5, 3\).*does not broadcast.*g\.unsqueeze\(-1\)"):
        g.transform_points(x)
    with pytest.raises(ValueError, match="vectors of shape"):
        g.transform_vectors(x)
    with pytest.raises(ValueError, match=r"cannot compose SE3 of batch shape \(2,\) with SE3 of batch shape \(5,\)"):
        g @ SE3.identity((5,), dtype=F64)
    # gradients through the merged path
    R = g.rotation.clone().requires_grad_(True)
    xx = x.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda R, x: SE3.unchecked(R, torch.zeros(3, dtype=F64)).transform_points(x),
                                    (R[0].detach().requires_grad_(True), xx))
    SE3.unchecked(R, g.translation).unsqueeze(-1).transform_points(xx).sum().backward()
    assert torch.isfinite(R.grad).all() and torch.isfinite(xx.grad).all()


def test_indexing_and_shapes():
    g = SE3.random((2, 3, 4), generator=torch.Generator().manual_seed(1), dtype=F64)
    assert g.shape == (2, 3, 4) and g.ndim == 3 and len(g) == 2 and g.numel() == 24
    assert g[0].shape == (3, 4)
    assert g[:, 1].shape == (2, 4)
    assert g[..., 0].shape == (2, 3)
    assert g[0, ..., 1:3].shape == (3, 2)
    assert g[None].shape == (1, 2, 3, 4)
    assert g[torch.tensor([1, 0, 1])].shape == (3, 3, 4)
    mask = torch.zeros(2, 3, dtype=torch.bool)
    mask[0, 1] = mask[1, 2] = True
    assert g[mask].shape == (2, 4)
    assert torch.equal(g[..., 0].rotation, g.rotation[:, :, 0])
    assert torch.equal(g[1, 2, 3].translation, g.translation[1, 2, 3])
    with pytest.raises(IndexError):
        g[0, 0, 0, 0]
    with pytest.raises(IndexError):
        g[5]
    assert [h.shape for h in g] == [(3, 4), (3, 4)]
    assert g.reshape(6, 4).shape == (6, 4) and g.reshape((-1,)).shape == (24,) and g.view(4, 6).shape == (4, 6)
    assert g.flatten().shape == (24,) and g.flatten(1).shape == (2, 12) and g.flatten(0, 1).shape == (6, 4)
    assert g.unsqueeze(0).shape == (1, 2, 3, 4) and g.unsqueeze(-1).shape == (2, 3, 4, 1)
    assert g.unsqueeze(1).squeeze(1).shape == (2, 3, 4) and g.unsqueeze(2).squeeze().shape == (2, 3, 4)
    assert g[:, :1].expand(2, 5, 4).shape == (2, 5, 4) and g[:, :1].expand(-1, 5, -1).shape == (2, 5, 4)
    assert g[:1].broadcast_to((3, 3, 4)).shape == (3, 3, 4)
    assert g.movedim(2, 0).shape == (4, 2, 3)
    assert_se3_close(g.reshape(24).reshape(2, 3, 4), g, 0.0, 0.0)
    with pytest.raises(TypeError):
        len(SE3.identity())
    with pytest.raises(IndexError):
        g.unsqueeze(5)


def test_stack_cat():
    gen = torch.Generator().manual_seed(2)
    a, b = SE3.random((3,), generator=gen, dtype=F64), SE3.random((3,), generator=gen, dtype=F64)
    s = SE3.stack([a, b])
    assert s.shape == (2, 3) and torch.equal(s[1].rotation, b.rotation)
    assert SE3.stack([a, b], dim=-1).shape == (3, 2) and SE3.stack([a[0], b[0]]).shape == (2,)
    c = SE3.cat([a, b])
    assert c.shape == (6,) and torch.equal(c[3:].translation, b.translation)
    assert SE3.cat([s, s], dim=1).shape == (2, 6)
    with pytest.raises(ValueError):
        SE3.stack([])
    with pytest.raises(TypeError):
        SE3.cat([a, a.rotation])


def test_dtype_device_autograd_helpers():
    g = SE3.random((2,), generator=torch.Generator().manual_seed(3), dtype=F64)
    assert g.dtype == F64 and g.device == torch.device("cpu")
    h = g.to(dtype=torch.float32)
    assert h.dtype == torch.float32 and h.rotation.dtype == h.translation.dtype == torch.float32
    assert g.float().dtype == torch.float32 and h.double().dtype == F64 and g.to("cpu").device.type == "cpu"
    assert g.cpu().shape == (2,)
    with pytest.raises(TypeError):
        g.to(torch.int64)
    R = g.rotation.clone().requires_grad_()
    t = g.translation.clone().requires_grad_()
    k = SE3(R, t)
    assert k.requires_grad and not k.detach().requires_grad
    y = (k @ k).transform_points(torch.ones(3, dtype=F64)).sum()
    y.backward()
    assert R.grad is not None and torch.isfinite(R.grad).all() and torch.isfinite(t.grad).all()
    c = g.clone()
    assert c.rotation.data_ptr() != g.rotation.data_ptr() and g.allclose(c)
    assert "SE3(shape=(2,)" in repr(g) and "translation=" in repr(g[0])


def test_random_and_identity():
    a = SE3.random((5,), generator=torch.Generator().manual_seed(7), translation_scale=100.0, dtype=F64)
    b = SE3.random((5,), generator=torch.Generator().manual_seed(7), translation_scale=100.0, dtype=F64)
    assert a.allclose(b, rtol=0, atol=0)
    assert float(a.translation.abs().max()) > 10
    SE3(a.rotation, a.translation)  # valid
    e = SE3.identity((2, 3), dtype=torch.float32)
    assert e.shape == (2, 3) and e.dtype == torch.float32
    assert torch.equal(e.as_matrix(), torch.eye(4).expand(2, 3, 4, 4))
    assert SE3.identity().shape == () and SE3.identity(4).shape == (4,)


@given(gst.se3_elements(dtype=torch.float32, batch_shape=shapes, max_translation=10.0), gst.tensors((3,), dtype=torch.float32))
def test_float32(g, x):
    assert g.dtype == torch.float32
    y = g.inverse().transform_points(g.transform_points(x))
    assert y.dtype == torch.float32
    assert torch.allclose(y, x.expand_as(y), atol=1e-5 * (1 + float(g.translation.abs().max()) if g.numel() else 1))
    assert_se3_close(SE3.exp(g.log()), g, atol_t=5e-5 * (1 + (float(g.translation.abs().max()) if g.numel() else 0)), atol_r=5e-6)


# ------------------------------------------------------------------------------------------------
# validation
# ------------------------------------------------------------------------------------------------

I3 = torch.eye(3, dtype=F64)
Z3 = torch.zeros(3, dtype=F64)


@pytest.mark.parametrize(
    "R, t, exc, pattern",
    [
        (torch.eye(4, dtype=F64), Z3, ValueError, r"rotation: expected shape \(\.\.\., 3, 3\), got \(4, 4\)"),
        (I3, torch.zeros(4, dtype=F64), ValueError, r"translation: expected shape \(\.\.\., 3\)"),
        (I3 * 1.1, Z3, ValueError, r"rotation: expected rotation matrices .*R\^T R - I"),
        (torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=F64)), Z3, ValueError, r"rotation .*det"),
        (I3.clone().index_put_((torch.tensor(0), torch.tensor(0)), torch.tensor(float("nan"), dtype=F64)), Z3, ValueError, "rotation: expected finite"),
        (I3, torch.tensor([0.0, float("inf"), 0.0], dtype=F64), ValueError, "translation: expected finite"),
        (I3, torch.tensor([0.0, float("nan"), 0.0], dtype=F64), ValueError, "translation: expected finite"),
        (I3, Z3.float(), TypeError, "rotation, translation: expected the same dtype"),
        (torch.eye(3, dtype=torch.int64), Z3, TypeError, "rotation: expected a floating-point tensor"),
        (I3, [0.0, 0.0, 0.0], TypeError, "translation: expected a torch.Tensor"),
    ],
)
def test_bad_inputs(R, t, exc, pattern):
    with pytest.raises(exc, match=pattern):
        SE3(R, t)


def test_bad_conversions_name_the_argument():
    T = torch.eye(4, dtype=F64)
    T[3, 0] = 1.0
    with pytest.raises(ValueError, match="matrix: expected bottom row"):
        SE3.from_matrix(T)
    with pytest.raises(ValueError, match="matrix: expected shape"):
        SE3.from_matrix(torch.eye(3, dtype=F64))
    with pytest.raises(ValueError, match="quat_wxyz: expected unit quaternions"):
        SE3.from_pos_quat_wxyz(Z3, torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=F64))
    with pytest.raises(ValueError, match="quat_xyzw: expected shape"):
        SE3.from_pos_quat_xyzw(Z3, torch.zeros(3, dtype=F64))
    with pytest.raises(ValueError, match="position: expected finite"):
        SE3.from_pos_quat_wxyz(torch.tensor([float("nan"), 0, 0], dtype=F64), torch.tensor([1.0, 0, 0, 0], dtype=F64))
    with pytest.raises(ValueError, match="rotvec: expected shape"):
        SE3.from_pos_rotvec(Z3, torch.zeros(4, dtype=F64))
    with pytest.raises(ValueError, match="twist: expected shape"):
        SE3.exp(torch.zeros(3, dtype=F64))
    g = SE3.identity(dtype=F64)
    with pytest.raises(ValueError, match="points: expected shape"):
        g.transform_points(torch.zeros(2, dtype=F64))
    with pytest.raises(TypeError, match="vectors: expected the SE3's dtype"):
        g.transform_vectors(torch.zeros(3))
    with pytest.raises(TypeError):
        g @ torch.eye(3, dtype=F64)
    with pytest.raises(TypeError):
        torch.eye(3, dtype=F64) @ g
    with pytest.raises(TypeError, match="other: expected an SE3"):
        g.relative_to(I3)


def test_unchecked_and_tolerance():
    bad = SE3.unchecked(I3 * 2.0, Z3)  # no validation on the hot path
    assert torch.equal(bad.rotation, I3 * 2.0)
    # float32 rounding of a rotation passes, float64 validation is tighter but accepts float32 data
    R = so3.random_rotation((100,), generator=torch.Generator().manual_seed(0), dtype=torch.float32)
    SE3(R, torch.zeros(100, 3))
    SE3(R.double(), torch.zeros(100, 3, dtype=F64))
    with pytest.raises(ValueError, match="rotation"):
        SE3(R.double() + 1e-4, torch.zeros(100, 3, dtype=F64))
