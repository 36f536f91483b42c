"""FisheyeCamera / EquidistantCamera: round trips past 90 degrees, the OpenCV oracle, the valid domain,
derivatives, the principal point, batching and validation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from geotok.cameras import EquidistantCamera, FisheyeCamera
from geotok.cameras.fisheye import distorted_angle

DEG100 = math.radians(100.0)
DEG110 = math.radians(110.0)


def K_of(fx, fy, cx, cy, skew=0.0, dtype=torch.float64):
    return torch.tensor([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype)


@st.composite
def fisheye_cameras(draw, dtype=torch.float64, skew=True, min_incidence=DEG110, batch=()):
    """Kannala-Brandt cameras whose image covers roughly 60 to 110 degrees of incidence."""
    width = draw(st.integers(16, 320))
    height = draw(st.integers(16, 240))
    half = 0.5 * min(width, height)
    fx = half / draw(st.floats(1.0, 1.9))  # the short half-side sees theta_d = 1.0 .. 1.9
    fy = fx * draw(st.floats(0.9, 1.1))
    cx = (width - 1) / 2 + draw(st.floats(-0.05, 0.05)) * width
    cy = (height - 1) / 2 + draw(st.floats(-0.05, 0.05)) * height
    s = draw(st.floats(-0.02, 0.02)) * fx if skew else 0.0
    n = int(np.prod(batch)) if batch else 1
    ks = [
        [draw(st.floats(-0.05, 0.05)), draw(st.floats(-0.01, 0.01)), draw(st.floats(-2e-3, 2e-3)),
         draw(st.floats(-3e-4, 3e-4))]
        for _ in range(n)
    ]
    k = torch.tensor(ks, dtype=dtype).reshape(tuple(batch) + (4,))
    try:
        cam = FisheyeCamera(K_of(fx, fy, cx, cy, s, dtype), k, width=width, height=height)
    except ValueError as exc:  # the polynomial stops increasing inside the image: not this test's subject
        assert "monotonic" in str(exc)
        assume(False)
    assume(bool((cam.max_incidence >= min_incidence).all()))
    return cam


def directions(theta, phi):
    return torch.stack([theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()], dim=-1)


@given(fisheye_cameras(), st.integers(0, 2**31 - 1))
def test_round_trip_past_90_degrees(cam, seed):
    gen = torch.Generator().manual_seed(seed)
    theta_hi = min(float(cam.max_incidence), DEG110) * 0.999
    theta = torch.rand(200, generator=gen, dtype=torch.float64) * theta_hi
    theta[:4] = torch.tensor([0.0, 1e-9, DEG100, theta_hi], dtype=torch.float64)
    phi = torch.rand(200, generator=gen, dtype=torch.float64) * 2 * math.pi
    d = directions(theta, phi)
    depth = torch.rand(200, 1, generator=gen, dtype=torch.float64) * 5 + 0.1
    px, valid = cam.project(d * depth)
    assert valid.all()
    d_back, valid = cam.unproject(px)
    assert valid.all()
    torch.testing.assert_close(d_back, d, atol=1e-10, rtol=0)
    px_back, valid = cam.project(d_back)
    assert valid.all()
    torch.testing.assert_close(px_back, px, atol=1e-8 * (1 + float(px.abs().max())), rtol=0)


@given(fisheye_cameras(dtype=torch.float32), st.integers(0, 2**31 - 1))
def test_round_trip_float32(cam, seed):
    gen = torch.Generator().manual_seed(seed)
    theta = torch.rand(100, generator=gen) * DEG100
    phi = torch.rand(100, generator=gen) * 2 * math.pi
    d = directions(theta, phi)
    px, valid = cam.project(d)
    assert valid.all()
    d_back, valid = cam.unproject(px)
    assert valid.all()
    torch.testing.assert_close(d_back, d, atol=2e-5, rtol=0)


@given(fisheye_cameras(skew=False, min_incidence=math.radians(80)), st.integers(0, 2**31 - 1))
def test_agrees_with_opencv_fisheye(cam, seed):
    """cv2.fisheye works on the z = 1 plane: compare where it is valid (incidence < 80 degrees)."""
    gen = torch.Generator().manual_seed(seed)
    theta = torch.rand(100, generator=gen, dtype=torch.float64) * math.radians(75)
    phi = torch.rand(100, generator=gen, dtype=torch.float64) * 2 * math.pi
    d = directions(theta, phi)
    K = cam.intrinsics.numpy()
    D = cam.distortion.numpy().reshape(4, 1)
    ref_px, _ = cv2.fisheye.projectPoints(d.numpy().reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    px, _ = cam.project(d)
    np.testing.assert_allclose(px.numpy(), ref_px.reshape(-1, 2), atol=1e-7 * (1 + np.abs(ref_px).max()))
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-14)
    und = cv2.fisheye.undistortPoints(px.numpy().reshape(-1, 1, 2), K, D, criteria=criteria).reshape(-1, 2)
    ray = np.concatenate([und, np.ones((len(und), 1))], axis=1)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    d_ours, valid = cam.unproject(px)
    assert valid.all()
    np.testing.assert_allclose(d_ours.numpy(), ray, atol=1e-8)


@given(fisheye_cameras(skew=True, min_incidence=math.radians(80)), st.integers(0, 2**31 - 1))
def test_skew_matches_opencv_fisheye_alpha(cam, seed):
    """OpenCV's fisheye ignores K[0, 1] and takes the skew as alpha: u = fx (x_d + alpha y_d) + cx."""
    gen = torch.Generator().manual_seed(seed)
    theta = torch.rand(50, generator=gen, dtype=torch.float64) * math.radians(75)
    phi = torch.rand(50, generator=gen, dtype=torch.float64) * 2 * math.pi
    d = directions(theta, phi)
    K = cam.intrinsics.numpy().copy()
    alpha = K[0, 1] / K[0, 0]
    K[0, 1] = 0.0
    ref, _ = cv2.fisheye.projectPoints(d.numpy().reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K,
                                       cam.distortion.numpy().reshape(4, 1), alpha=alpha)
    px, _ = cam.project(d)
    np.testing.assert_allclose(px.numpy(), ref.reshape(-1, 2), atol=1e-7 * (1 + np.abs(ref).max()))


@given(st.integers(0, 2**31 - 1), st.floats(30.0, 300.0))
def test_zero_distortion_equals_equidistant(seed, f):
    gen = torch.Generator().manual_seed(seed)
    K = K_of(f, 1.05 * f, 99.5, 80.0, 0.7)
    fish = FisheyeCamera(K, torch.zeros(4, dtype=torch.float64), width=200, height=160)
    eq = EquidistantCamera(K, width=200, height=160)
    assert eq.model == "equidistant" and fish.model == "fisheye"
    torch.testing.assert_close(eq.max_incidence, torch.tensor(math.pi, dtype=torch.float64))
    px = torch.rand(50, 2, generator=gen, dtype=torch.float64) * torch.tensor([200.0, 160.0], dtype=torch.float64)
    a, ja, va = fish.unproject_jacobian(px)
    b, jb, vb = eq.unproject_jacobian(px)
    torch.testing.assert_close(a, b, atol=1e-14, rtol=0)
    torch.testing.assert_close(ja, jb, atol=1e-14, rtol=0)
    assert torch.equal(va, vb)
    # equidistant: |m| equals the incidence angle exactly
    pts = torch.randn(50, 3, generator=gen, dtype=torch.float64)
    pe, _ = eq.project(pts)
    m = torch.stack([(pe[:, 0] - 99.5 - 0.7 * (pe[:, 1] - 80.0) / (1.05 * f)) / f, (pe[:, 1] - 80.0) / (1.05 * f)], -1)
    theta = torch.atan2(pts[:, :2].norm(dim=-1), pts[:, 2])
    torch.testing.assert_close(m.norm(dim=-1), theta, atol=1e-10, rtol=0)
    torch.testing.assert_close(fish.project(pts)[0], pe, atol=1e-10, rtol=0)


@settings(max_examples=60)  # five reverse-mode Jacobians per example
@given(fisheye_cameras(), st.integers(0, 2**31 - 1))
def test_unproject_jacobian_is_exact(cam, seed):
    gen = torch.Generator().manual_seed(seed)
    theta = torch.rand(5, generator=gen, dtype=torch.float64) * DEG100
    theta[0] = 0.0  # the principal point
    phi = torch.rand(5, generator=gen, dtype=torch.float64) * 2 * math.pi
    px, _ = cam.project(directions(theta, phi))
    d, jac, valid = cam.unproject_jacobian(px)
    assert valid.all() and torch.isfinite(jac).all()
    for i in range(5):
        ref = torch.autograd.functional.jacobian(lambda p: cam.unproject(p)[0], px[i])
        torch.testing.assert_close(jac[i], ref, atol=1e-9, rtol=1e-7)
    # the columns are tangent to the unit sphere
    torch.testing.assert_close((jac * d.unsqueeze(-1)).sum(-2), torch.zeros(5, 2, dtype=torch.float64), atol=1e-12, rtol=0)


def test_implicit_gradients_match_finite_differences():
    K = K_of(40.0, 42.0, 50.0, 40.0, 0.3).requires_grad_(True)
    k = torch.tensor([0.03, -0.004, 0.001, -1e-4], dtype=torch.float64, requires_grad=True)
    px = torch.tensor([[10.0, 5.0], [50.0, 40.0], [90.0, 70.0], [51.0, 38.0]], dtype=torch.float64, requires_grad=True)

    def f(px, K, k):
        return FisheyeCamera(K, k, width=100, height=80).unproject(px)[0]

    assert torch.autograd.gradcheck(f, (px, K, k))

    def g(pts, k):
        return FisheyeCamera(K.detach(), k, width=100, height=80).project(pts)[0]

    pts = torch.tensor([[0.3, -0.2, 1.0], [0.0, 0.0, 2.0], [1.0, 0.5, -0.2]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(g, (pts, k))


def test_principal_point_has_no_nan():
    K = K_of(40.0, 40.0, 50.0, 40.0).requires_grad_(True)
    k = torch.tensor([0.03, -0.004, 0.001, -1e-4], dtype=torch.float64, requires_grad=True)
    cam = FisheyeCamera(K, k, width=100, height=80)
    px = torch.tensor([[50.0, 40.0]], dtype=torch.float64, requires_grad=True)
    d, jac, valid = cam.unproject_jacobian(px)
    assert d.tolist() == [[0.0, 0.0, 1.0]] and bool(valid.all())
    (d.sum() + jac.sum()).backward()
    for t in (px, K, k):
        assert torch.isfinite(t.grad).all()
    pts = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64, requires_grad=True)
    p, valid = cam.project(pts)
    torch.testing.assert_close(p.detach(), torch.tensor([[50.0, 40.0]], dtype=torch.float64))
    p.sum().backward()
    assert torch.isfinite(pts.grad).all()


def test_outside_the_valid_domain_is_masked():
    K = K_of(20.0, 20.0, 50.0, 40.0)
    cam = FisheyeCamera(K, torch.zeros(4, dtype=torch.float64), width=100, height=80, max_incidence=math.radians(60))
    theta = torch.tensor([0.5, math.radians(59.9), math.radians(61), math.radians(120), math.pi], dtype=torch.float64)
    pts = directions(theta, torch.full_like(theta, 0.3))
    px, valid = cam.project(pts)
    assert valid.tolist() == [True, True, False, False, False]
    assert torch.isfinite(px).all()
    # pixels farther than theta_d(max_incidence) from the principal point
    far = torch.tensor([[50.0 + 20.0 * 1.2, 40.0], [99.0, 79.0], [50.0, 40.0]], dtype=torch.float64)
    d, valid = cam.unproject(far)
    assert valid.tolist() == [False, False, True]
    assert torch.isfinite(d).all()
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(3, dtype=torch.float64))
    # the placeholder of an invalid pixel lies on the domain border
    torch.testing.assert_close(torch.acos(d[0, 2]), torch.tensor(math.radians(60), dtype=torch.float64))
    # points behind the camera and the origin
    px, valid = cam.project(torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]], dtype=torch.float64))
    assert not valid.any() and torch.isfinite(px).all()


def test_non_monotonic_distortion_is_rejected():
    k = torch.tensor([-0.5, 0.0, 0.0, 0.0], dtype=torch.float64)  # d theta_d/d theta = 1 - 1.5 theta^2: peak at 0.816 rad
    wide = K_of(20.0, 20.0, 50.0, 40.0)  # corners at |m| ~ 3.2 > theta_d max ~ 0.544
    with pytest.raises(ValueError, match="distortion polynomial is not monotonic over the image"):
        FisheyeCamera(wide, k, width=100, height=80)
    with pytest.raises(ValueError, match="not monotonic on \\[0, max_incidence\\]"):
        FisheyeCamera(wide, k, width=100, height=80, max_incidence=1.2)
    # a narrow image inside the increasing range is fine; points beyond the peak are masked
    narrow = K_of(200.0, 200.0, 50.0, 40.0)
    cam = FisheyeCamera(narrow, k, width=100, height=80)
    assert abs(float(cam.max_incidence) - math.sqrt(1 / 1.5)) < 2e-3
    _, valid = cam.project(directions(torch.tensor([0.5, 1.0], dtype=torch.float64), torch.zeros(2, dtype=torch.float64)))
    assert valid.tolist() == [True, False]
    # an explicit max_incidence inside the increasing range is accepted
    FisheyeCamera(wide, k, width=100, height=80, max_incidence=0.7)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(distortion=[0.1, 0.0, 0.0]), r"distortion must have shape \(\.\.\., 4\)"),
        (dict(distortion=[float("nan"), 0.0, 0.0, 0.0]), "distortion: expected finite values"),
        (dict(distortion=None), "distortion .* is required"),
        (dict(distortion=[0.0] * 4, max_incidence=4.0), r"max_incidence must lie in \(0, pi\]"),
        (dict(distortion=[0.0] * 4, max_incidence=-1.0), r"max_incidence must lie in \(0, pi\]"),
        (dict(distortion=[0.0] * 4, newton_steps=-1), "newton_steps"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FisheyeCamera(K_of(40.0, 40.0, 50.0, 40.0), width=100, height=80, **kwargs)


def test_bad_intrinsics_raise():
    with pytest.raises(ValueError, match="positive focal"):
        FisheyeCamera(K_of(-40.0, 40.0, 50.0, 40.0), [0.0] * 4, width=100, height=80)
    with pytest.raises(ValueError, match="singular"):
        FisheyeCamera(K_of(40.0, 0.0, 50.0, 40.0), [0.0] * 4, width=100, height=80)
    with pytest.raises(ValueError, match="does not broadcast"):
        FisheyeCamera(K_of(40.0, 40.0, 50.0, 40.0).expand(3, 3, 3), torch.zeros(2, 4), width=100, height=80)
    with pytest.raises(TypeError, match="no distortion"):
        EquidistantCamera(K_of(40.0, 40.0, 50.0, 40.0), width=100, height=80, distortion=[0.0] * 4)


@settings(max_examples=60)  # four cameras built per example
@given(fisheye_cameras(batch=(3,)), st.integers(0, 2**31 - 1))
def test_batched_cameras_match_per_sample(cam, seed):
    assert cam.batch_shape == (3,)
    gen = torch.Generator().manual_seed(seed)
    px = torch.rand(3, 4, 6, 2, generator=gen, dtype=torch.float64) * torch.tensor([cam.width, cam.height], dtype=torch.float64)
    d, jac, valid = cam.unproject_jacobian(px)
    for b in range(3):
        single = FisheyeCamera(cam.intrinsics[b], cam.distortion[b], width=cam.width, height=cam.height)
        db, jb, vb = single.unproject_jacobian(px[b])
        torch.testing.assert_close(d[b], db, atol=1e-12, rtol=0)
        torch.testing.assert_close(jac[b], jb, atol=1e-12, rtol=0)
        assert torch.equal(valid[b], vb)
        torch.testing.assert_close(single.max_incidence, cam.max_incidence[b])


def test_distorted_angle():
    k = torch.tensor([0.1, 0.01, 0.001, 0.0001], dtype=torch.float64)
    th = torch.tensor(0.7, dtype=torch.float64)
    expected = 0.7 * (1 + 0.1 * 0.7**2 + 0.01 * 0.7**4 + 0.001 * 0.7**6 + 0.0001 * 0.7**8)
    assert abs(float(distorted_angle(th, k)) - expected) < 1e-15
