"""Cell centres (incl. a real conv stack's geometry) and ray frames (construction, properties, equivariance)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from geotok.cameras import FisheyeCamera, PinholeCamera
from geotok.groups import SE3
from geotok.groups.validation import det3
from geotok.rays import cell_centers, conv_geometry, ray_frames
from geotok.testing import assert_equivariant, left_multiply_poses
from geotok.testing.strategies import dtypes, se3_elements

# ------------------------------------------------------------------------------------------ cell centres


def test_cell_centers_tile_the_image_evenly():
    c = cell_centers(84, 84, 3, 4, dtype=torch.float64)
    assert c.shape == (3, 4, 2)
    torch.testing.assert_close(c[0, :, 0], torch.tensor([(j + 0.5) * 21 - 0.5 for j in range(4)], dtype=torch.float64))
    torch.testing.assert_close(c[:, 0, 1], torch.tensor([(i + 0.5) * 28 - 0.5 for i in range(3)], dtype=torch.float64))
    # one cell: the image centre; as many cells as pixels: the pixel centres
    torch.testing.assert_close(cell_centers(5, 7, 1, 1)[0, 0], torch.tensor([3.0, 2.0]))
    full = cell_centers(5, 7, 5, 7)
    torch.testing.assert_close(full[2, 3], torch.tensor([3.0, 2.0]))


def test_cell_centers_with_stride_and_offset():
    c = cell_centers(96, 128, 3, 4, stride=32, offset=0)
    torch.testing.assert_close(c[..., 0][0], torch.tensor([0.0, 32.0, 64.0, 96.0]))
    c = cell_centers(96, 128, 3, 4, stride=(8, 16), offset=(1.5, 2.5))
    torch.testing.assert_close(c[1, 2], torch.tensor([2.5 + 16 * 2, 1.5 + 8]))
    # a stride alone is centred in its first block; it equals the even tiling when stride = H / H'
    torch.testing.assert_close(cell_centers(96, 128, 3, 4, stride=32), cell_centers(96, 128, 3, 4))
    with pytest.raises(ValueError, match="feature_width"):
        cell_centers(96, 128, 3, 0)
    with pytest.raises(ValueError, match="stride"):
        cell_centers(96, 128, 3, 4, stride=(1, 2, 3))
    with pytest.raises(ValueError, match="stride: expected a positive number"):
        cell_centers(96, 128, 3, 4, stride=-1)


def resnet18_like_trunk() -> nn.Sequential:
    """ResNet-18's spatial geometry: 7x7/2 conv, 3x3/2 max pool, three 3x3/2 stages (the 3x3/1 convs in
    each stage and the 1x1/2 shortcuts do not move the centres)."""
    c = 1
    layers = [nn.Conv2d(c, c, 7, 2, 3, bias=False), nn.GroupNorm(1, c), nn.ReLU(), nn.MaxPool2d(3, 2, 1)]
    layers += [nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.Conv2d(c, c, 3, 1, 1, bias=False)]
    for _ in range(3):
        layers += [nn.Conv2d(c, c, 3, 2, 1, bias=False), nn.Conv2d(c, c, 3, 1, 1, bias=False)]
    return nn.Sequential(*layers)


def measured_centres(net: nn.Module, size: int, rows: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    """Receptive-field centres along u measured with impulses: cell j responds to input columns [lo_j, hi_j]."""
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.constant_(m.weight, 1.0)
    net = nn.Sequential(*[m for m in net if not isinstance(m, (nn.GroupNorm, nn.BatchNorm2d))])
    x = torch.zeros(size, 1, rows, size)
    x[torch.arange(size), 0, rows // 2, torch.arange(size)] = 1.0  # image c has an impulse in column c
    with torch.no_grad():
        y = net(x)[:, 0]
    hits = (y.abs() > 0).any(1)  # (input col, output col)
    cols = torch.arange(size, dtype=torch.float64)[:, None].expand(hits.shape)
    lo = torch.where(hits, cols, torch.full_like(cols, math.inf)).amin(0)
    hi = torch.where(hits, cols, torch.full_like(cols, -math.inf)).amax(0)
    return lo, hi


def test_conv_geometry_of_a_real_resnet_trunk():
    net = resnet18_like_trunk()
    (sv, su), (ov, ou) = conv_geometry(net)
    assert (sv, su) == (32.0, 32.0) and (ov, ou) == (0.0, 0.0)
    size = 320
    lo, hi = measured_centres(net, size)
    Wf = lo.shape[0]
    assert Wf == size // 32
    centres = cell_centers(size, size, Wf, Wf, stride=(sv, su), offset=(ov, ou), dtype=torch.float64)[0, :, 0]
    # interior cells (receptive field not clipped by the zero padding): the centre is the midpoint
    rf = hi - lo
    interior = rf == rf.max()
    assert interior.sum() >= 3
    torch.testing.assert_close(centres[interior], ((lo + hi) / 2)[interior])
    # an even tiling would be 15.5 px off for this network
    even = cell_centers(size, size, Wf, Wf, dtype=torch.float64)[0, :, 0]
    assert float((even - centres).abs().min()) == 15.5


def test_conv_geometry_with_offsets_and_dilation():
    net = nn.Sequential(nn.Conv2d(1, 1, 4, 2, 0, bias=False), nn.Conv2d(1, 1, 3, 1, 0, dilation=2, bias=False))
    stride, offset = conv_geometry(net)
    assert stride == (2.0, 2.0) and offset == (1.5 + 2 * 2.0, 1.5 + 2 * 2.0)
    lo, hi = measured_centres(net, 40)
    centres = offset[1] + stride[1] * torch.arange(lo.shape[0], dtype=torch.float64)
    torch.testing.assert_close(centres, (lo + hi) / 2)
    assert conv_geometry([(3, 2, 1), ((5, 3), (1, 2), (2, 0))]) == ((2.0, 4.0), (0.0, 2.0))
    with pytest.raises(TypeError, match="layers"):
        conv_geometry(["conv"])
    with pytest.raises(ValueError, match="numeric padding"):
        conv_geometry([nn.Conv2d(1, 1, 3, padding="same")])


# ------------------------------------------------------------------------------------------ ray frames


@st.composite
def cameras(draw, dtype=torch.float64):
    kind = draw(st.sampled_from(["pinhole", "fisheye"]))
    width, height = draw(st.integers(16, 200)), draw(st.integers(16, 160))
    half = 0.5 * min(width, height)
    if kind == "pinhole":
        fx = half / draw(st.floats(0.2, 2.0))
    else:  # the image corners see theta_d = 0.5 .. 1.9 (up to ~110 degrees)
        fx = 0.5 * math.hypot(width, height) / draw(st.floats(0.5, 1.6))
    fy = fx * draw(st.floats(0.9, 1.1))
    cx = (width - 1) / 2 + draw(st.floats(-0.1, 0.1)) * width
    cy = (height - 1) / 2 + draw(st.floats(-0.1, 0.1)) * height
    s = draw(st.floats(-0.03, 0.03)) * fx
    K = torch.tensor([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype)
    if kind == "pinhole":
        return PinholeCamera(K, width=width, height=height)
    k = torch.tensor([draw(st.floats(-0.03, 0.03)), draw(st.floats(-3e-3, 3e-3)), 0.0, 0.0], dtype=dtype)
    return FisheyeCamera(K, k, width=width, height=height)


@settings(max_examples=80)  # three backward passes per example
@given(cameras(), se3_elements(batch_shape=(2,)), st.integers(1, 6), st.integers(1, 6))
def test_ray_frames_properties(cam, M, Hf, Wf):
    frames, valid = ray_frames(cam, M, feature_size=(Hf, Wf), return_valid=True)
    assert frames.shape == (2, Hf * Wf) and valid.all()
    R, t = frames.rotation, frames.translation
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(det3(R), torch.ones(2, Hf * Wf, dtype=torch.float64), atol=1e-12, rtol=0)
    # origin: the camera centre
    torch.testing.assert_close(t, M.translation[:, None].expand_as(t))
    # in the camera frame: z is the unprojected ray through the cell centre
    R_cam = M.rotation.transpose(-1, -2)[:, None] @ R
    px = cell_centers(cam.height, cam.width, Hf, Wf, dtype=torch.float64).reshape(-1, 2)
    d, _ = cam.unproject(px)
    torch.testing.assert_close(R_cam[..., 2], d.expand(2, -1, -1), atol=1e-12, rtol=0)
    # x along increasing u, y along increasing v (finite differences of the unprojection)
    h = 1e-4
    du = cam.unproject(px + torch.tensor([h, 0.0], dtype=torch.float64))[0] - cam.unproject(px - torch.tensor([h, 0.0], dtype=torch.float64))[0]
    dv = cam.unproject(px + torch.tensor([0.0, h], dtype=torch.float64))[0] - cam.unproject(px - torch.tensor([0.0, h], dtype=torch.float64))[0]
    assert bool(((R_cam[..., 0] * du).sum(-1) > 0).all())
    assert bool(((R_cam[..., 1] * dv).sum(-1) > 0).all())
    # x is exactly the normalized, z-orthogonalized derivative d(direction)/du (autograd reference: each
    # pixel's direction depends on that pixel only, so one backward pass per component gives every d d_k / du)
    px_req = px.clone().requires_grad_(True)
    d_req = cam.unproject(px_req)[0]
    jac = torch.stack(
        [torch.autograd.grad(d_req[:, k].sum(), px_req, retain_graph=True)[0][:, 0] for k in range(3)], dim=-1
    )
    ref = jac - (jac * d).sum(-1, keepdim=True) * d
    ref = ref / ref.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(R_cam[0, :, :, 0], ref, atol=1e-9, rtol=0)


def test_pinhole_principal_point_frame_is_the_camera_frame():
    cam = PinholeCamera(fx=100.0, fy=110.0, cx=40.0, cy=30.0, width=81, height=61)
    M = SE3.random(generator=torch.Generator().manual_seed(1))
    frames = ray_frames(cam, M, torch.tensor([[[40.0, 30.0]]]))
    torch.testing.assert_close(frames.rotation[0], M.rotation, atol=1e-6, rtol=0)
    # without extrinsics the frames are in the camera frame
    torch.testing.assert_close(ray_frames(cam, None, torch.tensor([[[40.0, 30.0]]])).rotation[0], torch.eye(3))


def test_fisheye_frames_past_90_degrees():
    K = torch.tensor([[20.0, 0.0, 50.0], [0.0, 20.0, 40.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    cam = FisheyeCamera(K, torch.tensor([0.01, -0.001, 0.0, 0.0], dtype=torch.float64), width=100, height=80)
    frames, valid = ray_frames(cam, None, feature_size=(8, 10), return_valid=True)
    assert valid.all()
    z = frames.rotation[..., 2]
    assert float(torch.rad2deg(torch.acos(z[:, 2].min()))) > 100  # the corners see behind the camera plane
    R = frames.rotation
    torch.testing.assert_close(R.transpose(-1, -2) @ R, torch.eye(3, dtype=torch.float64).expand_as(R), atol=1e-12, rtol=0)
    torch.testing.assert_close(det3(R), torch.ones(80, dtype=torch.float64), atol=1e-12, rtol=0)


def test_cells_outside_the_fisheye_domain_are_flagged():
    K = torch.tensor([[20.0, 0.0, 50.0], [0.0, 20.0, 40.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    cam = FisheyeCamera(K, torch.zeros(4, dtype=torch.float64), width=100, height=80, max_incidence=math.radians(90))
    frames, valid = ray_frames(cam, None, feature_size=(8, 10), return_valid=True)
    assert not valid.all() and valid.any()
    assert torch.isfinite(frames.rotation).all()
    R = frames.rotation
    torch.testing.assert_close(R.transpose(-1, -2) @ R, torch.eye(3, dtype=torch.float64).expand_as(R), atol=1e-12, rtol=0)


@settings(max_examples=100)
@given(cameras(), dtypes(), se3_elements(batch_shape=st.sampled_from([(), (3,)])), st.integers(0, 2**31 - 1))
def test_ray_frames_are_equivariant(cam, dtype, g, seed):
    """g drawn by geotok.testing's strategies: near identity, near pi, large translations; per-sample or global."""
    cam = cam.to(dtype)
    M = SE3.random((3,), generator=torch.Generator().manual_seed(seed), translation_scale=3.0, dtype=dtype)

    def fn(M):
        return ray_frames(cam, M, feature_size=(3, 4))

    assert_equivariant(fn, (M,), left_multiply_poses, left_multiply_poses, g=g)


@given(se3_elements(batch_shape=(3,)), se3_elements())
def test_ray_frames_compose_with_extrinsics(M, g):
    cam = PinholeCamera(fx=torch.tensor(60.0, dtype=torch.float64), fy=60.0, cx=31.5, cy=23.5, width=64, height=48)
    base = ray_frames(cam, M, feature_size=(2, 3))
    moved = ray_frames(cam, g @ M, feature_size=(2, 3))
    expected = g @ base
    torch.testing.assert_close(moved.rotation, expected.rotation, atol=1e-9, rtol=0)
    scale = 1 + float(expected.translation.abs().max())
    torch.testing.assert_close(moved.translation, expected.translation, atol=1e-12 * scale, rtol=0)
    cam_frames = ray_frames(cam, None, feature_size=(2, 3))
    torch.testing.assert_close(base.rotation, (M.unsqueeze(-1) @ cam_frames).rotation, atol=1e-12, rtol=0)


def test_batched_cameras_and_pixels():
    K = torch.tensor([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64).repeat(4, 1, 1)
    K[:, 0, 0] = torch.tensor([40.0, 50.0, 60.0, 70.0])
    cam = PinholeCamera(K, width=64, height=48)
    M = SE3.random((4,), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    frames = ray_frames(cam, M, feature_size=(2, 3))
    for b in range(4):
        single = ray_frames(cam[b], M[b], feature_size=(2, 3))
        torch.testing.assert_close(frames.rotation[b], single.rotation)
    # per-sample pixels
    px = cell_centers(48, 64, 2, 3, dtype=torch.float64).expand(4, 2, 3, 2).clone()
    px[1] += 3.0
    per = ray_frames(cam, M, px)
    torch.testing.assert_close(per.rotation[0], frames.rotation[0])
    assert not torch.allclose(per.rotation[1], frames.rotation[1])
    # a shared camera with per-sample extrinsics
    shared = ray_frames(cam[0], M, feature_size=(2, 3))
    assert shared.shape == (4, 6)


def test_gradients_flow_to_intrinsics_and_extrinsics():
    K = torch.tensor([[20.0, 0.0, 50.0], [0.0, 20.0, 40.0], [0.0, 0.0, 1.0]], dtype=torch.float64, requires_grad=True)
    k = torch.tensor([0.01, -0.001, 0.0, 0.0], dtype=torch.float64, requires_grad=True)
    t = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    M = SE3(torch.eye(3, dtype=torch.float64), t)
    frames = ray_frames(FisheyeCamera(K, k, width=100, height=80), M, feature_size=(3, 3))
    (frames.rotation.sum() + frames.translation.sum()).backward()
    assert torch.isfinite(K.grad).all() and K.grad.abs().sum() > 0 and torch.isfinite(k.grad).all()
    assert torch.isfinite(t.grad).all()


def test_bad_inputs_raise():
    cam = PinholeCamera(fx=60.0, fy=60.0, cx=31.5, cy=23.5, width=64, height=48)
    mirrored, _ = cam.flip(horizontal=True)
    with pytest.raises(ValueError, match="mirrored"):
        ray_frames(mirrored, None, feature_size=(2, 2))
    rolled, flip = cam.flip(horizontal=True, vertical=True)
    ray_frames(rolled, flip, feature_size=(2, 2))  # a 180 degree roll is fine
    nan = torch.eye(4)
    nan[0, 3] = float("nan")
    with pytest.raises(ValueError, match="extrinsics: expected finite values"):
        ray_frames(cam, nan, feature_size=(2, 2))
    with pytest.raises(ValueError, match="extrinsics: expected finite values"):
        ray_frames(cam, SE3.unchecked(torch.eye(3), torch.tensor([0.0, float("nan"), 0.0])), feature_size=(2, 2))
    with pytest.raises(ValueError, match="extrinsics is not a rigid"):
        ray_frames(cam, 2 * torch.eye(4), feature_size=(2, 2))
    with pytest.raises(ValueError, match=r"extrinsics: expected an SE3 or a tensor of shape \(\.\.\., 4, 4\)"):
        ray_frames(cam, torch.eye(3), feature_size=(2, 2))
    with pytest.raises(TypeError, match="extrinsics"):
        ray_frames(cam, "identity", feature_size=(2, 2))
    with pytest.raises(ValueError, match="exactly one of pixels"):
        ray_frames(cam, None)
    with pytest.raises(ValueError, match="exactly one of pixels"):
        ray_frames(cam, None, torch.zeros(2, 2, 2), feature_size=(2, 2))
    with pytest.raises(ValueError, match="pixels must have shape"):
        ray_frames(cam, None, torch.zeros(2, 2, 3))
    with pytest.raises(ValueError, match="pixels must have shape"):
        ray_frames(cam, SE3.identity((3,)), torch.zeros(3, 1, 2, 2, 2))
    with pytest.raises(TypeError, match="camera"):
        ray_frames("camera", None, feature_size=(2, 2))
    with pytest.raises(ValueError, match="does not broadcast"):
        K = cam.intrinsics.expand(2, 3, 3)
        ray_frames(PinholeCamera(K, width=64, height=48), SE3.identity((3,)), feature_size=(2, 2))


def test_plotting_helpers_draw_cameras_rays_and_frames():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from geotok.plotting import plot_camera, plot_frames, plot_rays, set_axes_equal

    cam = FisheyeCamera(torch.tensor([[20.0, 0.0, 50.0], [0.0, 20.0, 40.0], [0.0, 0.0, 1.0]], dtype=torch.float64),
                        torch.zeros(4, dtype=torch.float64), width=100, height=80, max_incidence=math.radians(100))
    M = SE3.random(generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    frames = ray_frames(cam, M, feature_size=(2, 3))
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    plot_camera(ax, cam, M, scale=0.5, samples=10)
    # the corners lie beyond 100 degrees: the border has gaps (NaN) and no corner lines are drawn
    assert len(ax.lines) == 1
    assert np.isnan(np.asarray(ax.lines[0].get_data_3d(), dtype=float)).any()
    plot_rays(ax, M.translation, frames.rotation[..., 2], length=0.5)
    plot_frames(ax, frames, length=0.1, at_distance=0.5)
    assert len(ax.collections) == 4  # the rays, then the x, y and z axes
    set_axes_equal(ax, frames.translation)
    pin = PinholeCamera(fx=10.0, fy=10.0, cx=5.0, cy=5.0, width=11, height=11)
    plot_camera(ax, pin, M.as_matrix())
    assert len(ax.lines) == 1 + 1 + 4  # border + 4 corner lines
    with pytest.raises(ValueError, match="one camera"):
        plot_camera(ax, pin.expand((2,)))
    with pytest.raises(TypeError, match="frames"):
        plot_frames(ax, torch.eye(4))
    with pytest.raises(ValueError, match="directions"):
        plot_rays(ax, torch.zeros(3), torch.zeros(4, 2))
    plt.close(fig)
