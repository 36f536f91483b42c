"""Crop, resize and flip keep a 3D point on the same image content.

An image of a 3D point is rendered analytically (a Gaussian dot centred on the point's projection,
pixel (row i, column j) sampled at (u, v) = (j, i)); the image is cropped/resized/flipped with torch
ops; the dot's intensity centroid in the new image must be where the new camera projects the point.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.cameras import FisheyeCamera, PinholeCamera
from geotok.cameras.image_ops import center_crop, crop_image, flip_image, random_crop, resize_image

W, H = 120, 100


def cameras():
    K = torch.tensor([[70.0, 0.8, 59.3], [0.0, 72.0, 49.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return [
        PinholeCamera(K, width=W, height=H),
        FisheyeCamera(K * torch.tensor([[0.5, 0.5, 1.0], [1.0, 0.5, 1.0], [1.0, 1.0, 1.0]], dtype=torch.float64),
                      torch.tensor([0.02, -0.003, 0.0005, -5e-5], dtype=torch.float64), width=W, height=H),
    ]


def render_dot(pixel: torch.Tensor, height: int, width: int, sigma: float) -> torch.Tensor:
    """(1, height, width) image of a Gaussian dot centred at pixel (u, v)."""
    v = torch.arange(height, dtype=torch.float64)[:, None]
    u = torch.arange(width, dtype=torch.float64)[None, :]
    img = torch.exp(-((u - pixel[0]) ** 2 + (v - pixel[1]) ** 2) / (2 * sigma**2))
    return img[None]


def centroid(img: torch.Tensor) -> torch.Tensor:
    """(u, v) intensity centroid of a (..., 1, h, w) image."""
    img = img[..., 0, :, :].to(torch.float64)
    h, w = img.shape[-2:]
    v = torch.arange(h, dtype=torch.float64)[:, None]
    u = torch.arange(w, dtype=torch.float64)[None, :]
    total = img.sum((-1, -2))
    return torch.stack([(img * u).sum((-1, -2)) / total, (img * v).sum((-1, -2)) / total], -1)


def point_seen_at(cam, u: float, v: float, depth: float) -> torch.Tensor:
    d, valid = cam.unproject(torch.tensor([u, v], dtype=torch.float64))
    assert bool(valid)
    return d * depth


@pytest.mark.parametrize("cam_index", [0, 1])
@given(u=st.floats(15.0, W - 16.0), v=st.floats(15.0, H - 16.0), depth=st.floats(0.2, 5.0), data=st.data())
@settings(max_examples=30)
def test_crop_keeps_content(cam_index, u, v, depth, data):
    cam = cameras()[cam_index]
    P = point_seen_at(cam, u, v, depth)
    img = render_dot(cam.project(P)[0], H, W, sigma=2.0)
    ch = data.draw(st.integers(30, H))
    cw = data.draw(st.integers(30, W))
    # a window that contains the dot with a 12 px margin
    top = data.draw(st.integers(max(0, math.ceil(v + 12) - ch), min(H - ch, math.floor(v - 12))))
    left = data.draw(st.integers(max(0, math.ceil(u + 12) - cw), min(W - cw, math.floor(u - 12))))
    crop, new_cam = crop_image(img, cam, top, left, ch, cw)
    assert crop.shape == (1, ch, cw) and new_cam.image_size == (ch, cw)
    px, valid = new_cam.project(P)
    assert bool(valid)
    torch.testing.assert_close(centroid(crop), px, atol=1e-6, rtol=0)
    assert type(new_cam) is type(cam)
    torch.testing.assert_close(new_cam.distortion, cam.distortion)


@pytest.mark.parametrize("cam_index", [0, 1])
@given(u=st.floats(35.0, W - 36.0), v=st.floats(35.0, H - 36.0), sx=st.floats(0.55, 1.8), sy=st.floats(0.55, 1.8))
@settings(max_examples=30)
def test_resize_keeps_content(cam_index, u, v, sx, sy):
    cam = cameras()[cam_index]
    P = point_seen_at(cam, u, v, 1.0)
    img = render_dot(cam.project(P)[0], H, W, sigma=4.0)
    nh, nw = max(8, round(H * sy)), max(8, round(W * sx))
    small, new_cam = resize_image(img, cam, nh, nw)
    assert small.shape == (1, nh, nw)
    px, _ = new_cam.project(P)
    # the interpolation kernels are symmetric: the centroid moves exactly with the pixel mapping
    torch.testing.assert_close(centroid(small), px, atol=0.02, rtol=0)
    # a wrong convention (u' = u s, half a pixel off) would fail by more than the tolerance
    naive = P.new_tensor([cam.project(P)[0][0] * nw / W, cam.project(P)[0][1] * nh / H])
    if abs(nw / W - 1) > 0.2:
        assert float((naive - px).abs().max()) > 0.05


def test_resize_uint8_and_round_trip():
    cam = cameras()[0]
    img = (torch.rand(2, 3, H, W) * 255).to(torch.uint8)
    out, new_cam = resize_image(img, cam, 50, 60)
    assert out.dtype == torch.uint8 and out.shape == (2, 3, 50, 60)
    back = new_cam.resize(H, W)
    torch.testing.assert_close(back.intrinsics, cam.intrinsics, atol=1e-12, rtol=0)


@pytest.mark.parametrize("cam_index", [0, 1])
def test_random_crop_per_sample(cam_index):
    cam = cameras()[cam_index]
    gen = torch.Generator().manual_seed(3)
    B = 5
    P = point_seen_at(cam, 60.0, 50.0, 2.0)
    img = render_dot(cam.project(P)[0], H, W, sigma=2.0).expand(B, 1, H, W)
    crops, new_cam, offsets = random_crop(img, cam, 76, 90, generator=gen)
    assert crops.shape == (B, 1, 76, 90) and new_cam.batch_shape == (B,) and offsets.shape == (B, 2)
    assert len(set(map(tuple, offsets.tolist()))) > 1
    px, _ = new_cam.project(P.expand(B, 3))
    torch.testing.assert_close(centroid(crops), px, atol=1e-6, rtol=0)
    for b in range(B):
        top, left = offsets[b].tolist()
        torch.testing.assert_close(crops[b], img[b, :, top : top + 76, left : left + 90])


@given(B=st.integers(1, 3), T=st.integers(1, 3), seed=st.integers(0, 2**31 - 1))
@settings(max_examples=20, deadline=None)
def test_random_crop_shares_the_window_over_further_dims(B, T, seed):
    """(B, T, C, H, W): one window per sample, shared by its T images, drawn top first, then left."""
    cam = cameras()[0]
    img = torch.arange(B * T * 2 * H * W, dtype=torch.int64).reshape(B, T, 2, H, W)
    crops, new_cam, offsets = random_crop(img, cam, 30, 40, generator=torch.Generator().manual_seed(seed))
    gen = torch.Generator().manual_seed(seed)
    top = torch.randint(0, H - 30 + 1, (B,), generator=gen)
    left = torch.randint(0, W - 40 + 1, (B,), generator=gen)
    assert crops.shape == (B, T, 2, 30, 40) and crops.is_contiguous()
    assert torch.equal(offsets, torch.stack([top, left], -1))
    for b in range(B):
        t, l = int(top[b]), int(left[b])
        assert torch.equal(crops[b], img[b, ..., t : t + 30, l : l + 40])
    torch.testing.assert_close(new_cam.cx, cam.cx - left.to(cam.dtype), atol=0, rtol=0)
    torch.testing.assert_close(new_cam.cy, cam.cy - top.to(cam.dtype), atol=0, rtol=0)


def test_center_crop():
    cam = cameras()[0]
    img = torch.zeros(3, H, W)
    out, new_cam = center_crop(img, cam, 84, 100)
    assert out.shape == (3, 84, 100)
    torch.testing.assert_close(new_cam.cx, cam.cx - 10)
    torch.testing.assert_close(new_cam.cy, cam.cy - 8)


@pytest.mark.parametrize("cam_index", [0, 1])
@pytest.mark.parametrize("horizontal, vertical", [(True, True), (True, False), (False, True)])
def test_flip_keeps_content(cam_index, horizontal, vertical):
    cam = cameras()[cam_index]
    P = point_seen_at(cam, 37.3, 61.8, 1.5)
    img = render_dot(cam.project(P)[0], H, W, sigma=2.0)
    out, new_cam, flip = flip_image(img, cam, horizontal, vertical)
    # the new camera frame is the old one composed with `flip`: points in it are flip^-1 (P)
    px, valid = new_cam.project(flip.inverse().transform_points(P))
    assert bool(valid)
    torch.testing.assert_close(centroid(out), px, atol=1e-6, rtol=0)
    assert bool(new_cam.is_mirrored) == (horizontal != vertical)


def test_crop_validation():
    cam = cameras()[0]
    with pytest.raises(ValueError, match="top must lie in"):
        cam.crop(30, 0, 80, 80)
    with pytest.raises(ValueError, match="left: expected"):
        cam.crop(0, -1, 80, 80)
    with pytest.raises(ValueError, match="larger than the image"):
        cam.crop(0, 0, 200, 80)
    with pytest.raises(TypeError, match="height: expected an int"):
        cam.crop(0, 0, 80.5, 80)
    with pytest.raises(ValueError, match="non-integer"):
        cam.crop(torch.tensor([0.5]), 0, 80, 80)
    with pytest.raises(ValueError, match="images have size"):
        crop_image(torch.zeros(3, 10, 10), cam, 0, 0, 5, 5)
    with pytest.raises(ValueError, match="new_width"):
        cam.resize(10, 0)


@given(B=st.integers(2, 4), T=st.integers(1, 3), seed=st.integers(0, 2**31 - 1))
@settings(max_examples=20, deadline=None)
def test_random_crop_with_one_camera_per_image(B, T, seed):
    """A (B, T) camera (one per image of each sample): every image's camera takes its sample's window."""
    base = cameras()[0]
    K = base.intrinsics.expand(B, T, 3, 3).clone()
    K[..., 0, 2] += torch.arange(B * T, dtype=K.dtype).reshape(B, T)  # a different principal point per image
    cam = PinholeCamera(K, width=W, height=H)
    img = torch.arange(B * T * H * W, dtype=torch.int64).reshape(B, T, 1, H, W)
    crops, new_cam, offsets = random_crop(img, cam, 30, 40, generator=torch.Generator().manual_seed(seed))
    assert new_cam.batch_shape == (B, T)
    for b in range(B):
        top, left = offsets[b].tolist()
        assert torch.equal(crops[b], img[b, ..., top : top + 30, left : left + 40])
        for t in range(T):
            _, one = crop_image(img[b, t], PinholeCamera(K[b, t], width=W, height=H), top, left, 30, 40)
            torch.testing.assert_close(new_cam.intrinsics[b, t], one.intrinsics, atol=0, rtol=0)
