"""PinholeCamera: round trips, the OpenCV oracle, batching, derivatives, flips, validation, the factory."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.cameras import CAMERA_MODELS, EquidistantCamera, FisheyeCamera, PinholeCamera, camera_from_parameters

DTYPES = [torch.float64, torch.float32]
TOL = {torch.float64: 1e-9, torch.float32: 2e-4}


@st.composite
def pinhole_params(draw, skew: bool = True):
    width = draw(st.integers(8, 640))
    height = draw(st.integers(8, 480))
    fx = draw(st.floats(20.0, 800.0))
    fy = fx * draw(st.floats(0.8, 1.25))
    cx = draw(st.floats(0.0, width - 1.0))
    cy = draw(st.floats(0.0, height - 1.0))
    s = draw(st.floats(-0.05, 0.05)) * fx if skew else 0.0
    return dict(fx=fx, fy=fy, cx=cx, cy=cy, skew=s, width=width, height=height)


def make(params, dtype=torch.float64):
    p = dict(params)
    return PinholeCamera(fx=torch.tensor(p.pop("fx"), dtype=dtype), fy=p.pop("fy"), cx=p.pop("cx"), cy=p.pop("cy"),
                         skew=p.pop("skew"), **p)


@given(pinhole_params(), st.sampled_from(DTYPES), st.integers(0, 2**31 - 1))
def test_project_unproject_round_trip(params, dtype, seed):
    cam = make(params, dtype)
    gen = torch.Generator().manual_seed(seed)
    # pixels inside the image and well beyond it
    px = torch.rand(64, 2, generator=gen, dtype=torch.float64) * 3 - 1
    px = (px * torch.tensor([cam.width, cam.height], dtype=torch.float64)).to(dtype)
    d, valid = cam.unproject(px)
    assert valid.all()
    torch.testing.assert_close(torch.linalg.vector_norm(d, dim=-1), torch.ones(64, dtype=dtype), atol=TOL[dtype], rtol=0)
    depth = (torch.rand(64, 1, generator=gen, dtype=torch.float64) * 10 + 0.1).to(dtype)
    back, valid = cam.project(d * depth)
    assert valid.all()
    scale = float(px.abs().max()) + 1.0
    torch.testing.assert_close(back, px, atol=TOL[dtype] * scale * 10, rtol=0)


@given(pinhole_params(), st.integers(0, 2**31 - 1))
def test_unproject_project_points(params, seed):
    cam = make(params)
    gen = torch.Generator().manual_seed(seed)
    pts = torch.randn(50, 3, generator=gen, dtype=torch.float64)
    pts[:, 2] = pts[:, 2].abs() + 0.05
    px, valid = cam.project(pts)
    assert valid.all()
    d, _ = cam.unproject(px)
    torch.testing.assert_close(d, pts / pts.norm(dim=-1, keepdim=True), atol=1e-10, rtol=0)


def test_points_behind_are_invalid_and_finite():
    cam = PinholeCamera(fx=100.0, fy=100.0, cx=41.5, cy=41.5, width=84, height=84)
    pts = torch.tensor([[0.1, 0.2, -1.0], [0.0, 0.0, 0.0], [0.3, 0.1, 2.0]])
    px, valid = cam.project(pts)
    assert valid.tolist() == [False, False, True]
    assert torch.isfinite(px).all()


@given(pinhole_params(skew=False), st.integers(0, 2**31 - 1))
def test_agrees_with_opencv(params, seed):
    """cv2.projectPoints / cv2.undistortPoints with zero distortion (OpenCV returns the z = 1 plane)."""
    cam = make(params)
    gen = torch.Generator().manual_seed(seed)
    pts = torch.randn(40, 3, generator=gen, dtype=torch.float64)
    pts[:, 2] = pts[:, 2].abs() + 0.2
    K = cam.intrinsics.numpy()
    ref, _ = cv2.projectPoints(pts.numpy().reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.zeros(5))
    px, _ = cam.project(pts)
    np.testing.assert_allclose(px.numpy(), ref.reshape(-1, 2), atol=1e-7 * (1 + np.abs(ref).max()))
    und = cv2.undistortPoints(px.numpy().reshape(-1, 1, 2), K, np.zeros(5)).reshape(-1, 2)
    ray = np.concatenate([und, np.ones((len(und), 1))], axis=1)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    d, _ = cam.unproject(px)
    np.testing.assert_allclose(d.numpy(), ray, atol=1e-9)


@given(pinhole_params(), st.integers(0, 2**31 - 1))
def test_batched_intrinsics_match_per_sample(params, seed):
    gen = torch.Generator().manual_seed(seed)
    B = 3
    scale = torch.rand(B, generator=gen, dtype=torch.float64) + 0.5
    K = make(params).intrinsics.expand(B, 3, 3).clone()
    K[:, 0, 0] *= scale
    K[:, 1, 1] *= scale
    cam = PinholeCamera(K, width=params["width"], height=params["height"])
    assert cam.batch_shape == (B,)
    px = torch.rand(B, 5, 7, 2, generator=gen, dtype=torch.float64) * 50
    d, valid = cam.unproject(px)
    assert d.shape == (B, 5, 7, 3) and valid.shape == (B, 5, 7)
    for b in range(B):
        cb = PinholeCamera(K[b], width=params["width"], height=params["height"])
        torch.testing.assert_close(d[b], cb.unproject(px[b])[0], atol=1e-12, rtol=0)
        assert torch.allclose(cam[b].intrinsics, K[b])
    # leading size-1 dims broadcast against the batch
    d1, _ = cam.unproject(px[:1])
    assert d1.shape == (B, 5, 7, 3)
    with pytest.raises(ValueError, match="pixels"):
        cam.unproject(torch.zeros(2, 5, 2, dtype=torch.float64))


@settings(max_examples=60)  # six reverse-mode Jacobians per example
@given(pinhole_params(), st.integers(0, 2**31 - 1))
def test_unproject_jacobian_is_exact(params, seed):
    cam = make(params)
    gen = torch.Generator().manual_seed(seed)
    px = torch.rand(6, 2, generator=gen, dtype=torch.float64) * torch.tensor([cam.width, cam.height], dtype=torch.float64)
    d, jac, _ = cam.unproject_jacobian(px)
    for i in range(6):
        ref = torch.autograd.functional.jacobian(lambda p: cam.unproject(p)[0], px[i])
        torch.testing.assert_close(jac[i], ref, atol=1e-12, rtol=1e-9)


def test_gradients_are_finite_at_the_principal_point():
    K = torch.tensor([[100.0, 0.0, 41.5], [0.0, 100.0, 41.5], [0.0, 0.0, 1.0]], dtype=torch.float64, requires_grad=True)
    cam = PinholeCamera(K, width=84, height=84)
    px = torch.tensor([[41.5, 41.5]], dtype=torch.float64, requires_grad=True)
    d, _ = cam.unproject(px)
    assert d.tolist() == [[0.0, 0.0, 1.0]]
    d.sum().backward()
    assert torch.isfinite(px.grad).all() and torch.isfinite(K.grad).all()


def test_flip_both_axes_is_a_roll():
    cam = PinholeCamera(fx=90.0, fy=95.0, cx=30.2, cy=20.7, skew=1.5, width=64, height=48, )
    new, flip = cam.flip(horizontal=True, vertical=True)
    assert not bool(new.is_mirrored) and bool((new.fx > 0) & (new.fy > 0))
    torch.testing.assert_close(flip.rotation, torch.diag(torch.tensor([-1.0, -1.0, 1.0])))
    pts = torch.randn(20, 3)
    pts[:, 2] = pts[:, 2].abs() + 0.5
    px, _ = cam.project(pts)
    # the new camera frame is the old one rotated by the flip: points in it are R^T p
    px_new, _ = new.project(flip.inverse().transform_points(pts))
    expected = torch.stack([cam.width - 1 - px[:, 0], cam.height - 1 - px[:, 1]], -1)
    torch.testing.assert_close(px_new, expected, atol=1e-4, rtol=0)


@pytest.mark.parametrize("horizontal", [True, False])
def test_single_axis_flip_mirrors(horizontal):
    cam = PinholeCamera(fx=90.0, fy=95.0, cx=30.2, cy=20.7, skew=1.5, width=64, height=48)
    new, flip = cam.flip(horizontal=horizontal, vertical=not horizontal)
    assert bool(new.is_mirrored)
    torch.testing.assert_close(flip.rotation, torch.eye(3))
    pts = torch.randn(20, 3)
    pts[:, 2] = pts[:, 2].abs() + 0.5
    px, _ = cam.project(pts)
    px_new, _ = new.project(pts)
    if horizontal:
        expected = torch.stack([cam.width - 1 - px[:, 0], px[:, 1]], -1)
    else:
        expected = torch.stack([px[:, 0], cam.height - 1 - px[:, 1]], -1)
    torch.testing.assert_close(px_new, expected, atol=1e-4, rtol=0)
    d, _ = new.unproject(px_new)
    torch.testing.assert_close(d, pts / pts.norm(dim=-1, keepdim=True), atol=1e-5, rtol=0)
    # flipping back restores the camera
    back, _ = new.flip(horizontal=horizontal, vertical=not horizontal)
    torch.testing.assert_close(back.intrinsics, cam.intrinsics)


def test_in_image():
    cam = PinholeCamera(fx=10.0, fy=10.0, cx=1.5, cy=1.5, width=4, height=4)
    px = torch.tensor([[-0.5, -0.5], [3.5, 3.5], [-0.51, 0.0], [0.0, 3.51]])
    assert cam.in_image(px).tolist() == [True, True, False, False]


GOOD = [[100.0, 0.0, 41.5], [0.0, 100.0, 41.5], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "K, match",
    [
        ([[0.0, 0.0, 41.5], [0.0, 100.0, 41.5], [0.0, 0.0, 1.0]], "singular"),
        ([[100.0, 0.0, 41.5], [0.0, -100.0, 41.5], [0.0, 0.0, 1.0]], "positive focal"),
        ([[100.0, 0.0, float("nan")], [0.0, 100.0, 41.5], [0.0, 0.0, 1.0]], "finite"),
        ([[100.0, 0.0, 41.5], [3.0, 100.0, 41.5], [0.0, 0.0, 1.0]], "upper triangular"),
        ([[100.0, 0.0, 41.5], [0.0, 100.0, 41.5], [0.0, 0.0, 2.0]], "upper triangular"),
        ([[200.0, 0.0, 84.0], [0.0, 200.0, 84.0], [0.0, 0.0, 1.0]], "image size"),
        ([[100.0, 0.0, 41.5], [0.0, 100.0, 41.5]], r"shape \(\.\.\., 3, 3\)"),
    ],
)
def test_bad_intrinsics_raise(K, match):
    with pytest.raises(ValueError, match="intrinsics.*" + match if match != "singular" else "singular"):
        PinholeCamera(torch.tensor(K), width=84, height=84)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="width"):
        PinholeCamera(torch.tensor(GOOD), width=0, height=84)
    with pytest.raises(TypeError, match="height"):
        PinholeCamera(torch.tensor(GOOD), width=84, height=84.0)
    with pytest.raises(ValueError, match="not both"):
        PinholeCamera(torch.tensor(GOOD), width=84, height=84, fx=1.0)
    with pytest.raises(ValueError, match="fx, fy, cx, cy"):
        PinholeCamera(width=84, height=84, fx=1.0)
    cam = PinholeCamera(torch.tensor(GOOD), width=84, height=84)
    with pytest.raises(ValueError, match=r"points must have shape \(\.\.\., 3\)"):
        cam.project(torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"pixels must have shape \(\.\.\., 2\)"):
        cam.unproject(torch.zeros(4, 3))
    # negative focal lengths only on request (mirrored images)
    mirrored = PinholeCamera(torch.tensor([[-100.0, 0.0, 41.5], [0.0, 100.0, 41.5], [0.0, 0.0, 1.0]]),
                             width=84, height=84, allow_negative_focal=True)
    assert bool(mirrored.is_mirrored)


def test_factory():
    K = np.array(GOOD)
    cam = camera_from_parameters("pinhole", K, None, 84, 84)
    assert isinstance(cam, PinholeCamera) and cam.model == "pinhole" and cam.dtype == torch.float64
    assert isinstance(camera_from_parameters("pinhole", K, np.zeros(4), 84, 84), PinholeCamera)
    fish = camera_from_parameters("fisheye", K, np.array([0.01, 0.0, 0.0, 0.0]), 84, 84)
    assert isinstance(fish, FisheyeCamera) and fish.model == "fisheye"
    eq = camera_from_parameters("equidistant", K, None, 84, 84)
    assert isinstance(eq, EquidistantCamera) and eq.model == "equidistant"
    assert set(CAMERA_MODELS) == {"pinhole", "fisheye", "equidistant"}
    with pytest.raises(ValueError, match="model: expected one of"):
        camera_from_parameters("orthographic", K, None, 84, 84)
    with pytest.raises(ValueError, match="distortion"):
        camera_from_parameters("pinhole", K, np.array([0.1, 0.0, 0.0, 0.0]), 84, 84)
    with pytest.raises(ValueError, match="distortion is required"):
        camera_from_parameters("fisheye", K, None, 84, 84)
    with pytest.raises(ValueError, match="image size"):
        camera_from_parameters("pinhole", K, None, 40, 40)
