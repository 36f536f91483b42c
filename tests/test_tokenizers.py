"""RayTokenizer / PoseTokenizer / tokenize_views: shapes, masks, gradients, SE(3) equivariance, bad inputs."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import FeatureType, GeometricTokens
from geotok.cameras import EquidistantCamera, FisheyeCamera, PinholeCamera
from geotok.groups import SE3
from geotok.rays import ray_frames
from geotok.testing import assert_equivariant, left_multiply_poses, transform_tokens
from geotok.testing.strategies import dtypes, se3_elements
from geotok.tokenizers import PoseTokenizer, RayTokenizer, tokenize_views

FT = FeatureType(scalars=4, vectors=2, points=2)
B = 3


def three_cameras(dtype):
    """A per-sample pinhole (B,), a shared Kannala-Brandt fisheye and an equidistant camera, all different sizes."""
    K = torch.tensor([[70.0, 0.0, 41.5], [0.0, 70.0, 41.5], [0.0, 0.0, 1.0]], dtype=dtype).repeat(B, 1, 1)
    K[:, 0, 2] = torch.tensor([38.0, 41.5, 45.0], dtype=dtype)  # e.g. random crops
    pin = PinholeCamera(K, width=84, height=84)
    fish = FisheyeCamera(torch.tensor([[30.0, 0.2, 63.5], [0.0, 31.0, 47.5], [0.0, 0.0, 1.0]], dtype=dtype),
                         torch.tensor([0.02, -0.003, 4e-4, -2e-5], dtype=dtype), width=128, height=96)
    eq = EquidistantCamera(torch.tensor([[20.0, 0.0, 31.5], [0.0, 20.0, 23.5], [0.0, 0.0, 1.0]], dtype=dtype),
                           width=64, height=48)
    return pin, fish, eq


def feature_maps(dtype, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return [torch.randn(B, 8, h, w, generator=gen, dtype=torch.float64).to(dtype) for h, w in ((3, 3), (3, 4), (2, 2))]


@settings(max_examples=30)
@given(dtypes(), se3_elements(batch_shape=st.sampled_from([(), (B,)])), st.integers(0, 2**31 - 1))
def test_ray_tokenizer_is_equivariant_for_several_cameras(dtype, g, seed):
    """Three cameras at once (per-sample pinhole, fisheye, equidistant; moving and fixed); g from
    geotok.testing's strategies (near identity, near pi, large translations), global or per sample."""
    torch.manual_seed(seed)
    tok = RayTokenizer(8, FT).to(dtype)
    cams = three_cameras(dtype)
    maps = feature_maps(dtype, seed)
    gen = torch.Generator().manual_seed(seed)
    wrist = SE3.random((B,), generator=gen, translation_scale=2.0, dtype=dtype)  # a moving camera: per sample
    fixed = SE3.random((), generator=gen, translation_scale=2.0, dtype=dtype).expand(B)
    side = SE3.random((B,), generator=gen, translation_scale=2.0, dtype=dtype)

    def fn(m1, m2, m3):
        return tokenize_views([(maps[0], cams[0], m1), (maps[1], cams[1], m2), (maps[2], cams[2], m3)], tok)

    report = assert_equivariant(fn, (wrist, fixed, side), left_multiply_poses, transform_tokens, g=g)
    assert report.passed
    out = fn(wrist, fixed, side)
    assert out.features.shape == (B, 9 + 12 + 4, FT.dim) and out.poses.shape == (B, 25) and out.mask is None


@given(se3_elements(batch_shape=(B,)), se3_elements())
def test_transformed_extrinsics_give_transformed_poses_and_identical_features(M, g):
    tok = RayTokenizer(8, FT).double()
    cam = three_cameras(torch.float64)[1]
    fmap = feature_maps(torch.float64)[1]
    a = tok(fmap, cam, M)
    b = tok(fmap, cam, g @ M)
    assert torch.equal(a.features, b.features)
    expected = g.unsqueeze(-1) @ a.poses
    torch.testing.assert_close(b.poses.rotation, expected.rotation, atol=1e-9, rtol=0)
    scale = 1 + float(expected.translation.abs().max())
    torch.testing.assert_close(b.poses.translation, expected.translation, atol=1e-12 * scale, rtol=0)


def test_ray_tokenizer_features_and_poses():
    tok = RayTokenizer(8, "4s+2v+2p").double()
    pin = three_cameras(torch.float64)[0]
    fmap = feature_maps(torch.float64)[0]
    M = SE3.random((B,), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = tok(fmap, pin, M)
    assert isinstance(out, GeometricTokens) and out.feature_type == FT
    # features: the 1x1 projection (a linear map) of each cell, row-major order
    W, b = tok.proj.weight, tok.proj.bias
    ref = torch.einsum("oc,bchw->bhwo", W, fmap).reshape(B, 9, FT.dim) + b
    torch.testing.assert_close(out.features, ref)
    # poses: the ray frames of the cell centres of that camera and those extrinsics
    frames = ray_frames(pin, M, feature_size=(3, 3))
    torch.testing.assert_close(out.poses.rotation, frames.rotation)
    # per-sample intrinsics matter
    assert not torch.allclose(out.poses.rotation[0], out.poses.rotation[1])
    # gradients reach the projection and the camera
    K = pin.intrinsics.clone().requires_grad_(True)
    out = tok(fmap, PinholeCamera(K, width=84, height=84), M)
    (out.features.sum() + out.poses.rotation.sum()).backward()
    assert tok.proj.weight.grad is not None and torch.isfinite(K.grad).all() and K.grad.abs().sum() > 0


def test_ray_tokenizer_geometry_and_extra_batch_dims():
    pin = three_cameras(torch.float64)[0][0]
    tok = RayTokenizer(8, FT, stride=32, offset=0).double()
    fmap = torch.randn(2, B, 8, 2, 2, dtype=torch.float64)  # (T, B, C, H', W')
    M = SE3.random((2, B), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out = tok(fmap, pin, M)
    assert out.features.shape == (2, B, 4, FT.dim) and out.poses.shape == (2, B, 4)
    expected = ray_frames(pin, M, feature_size=(2, 2), stride=32, offset=0)
    torch.testing.assert_close(out.poses.rotation, expected.rotation)
    even = RayTokenizer(8, FT).double()
    even.load_state_dict(tok.state_dict())
    assert not torch.allclose(even(fmap, pin, M).poses.rotation, out.poses.rotation)
    # a 4x4 matrix works as extrinsics too
    torch.testing.assert_close(tok(fmap, pin, M.as_matrix()).poses.rotation, out.poses.rotation)


def test_cells_outside_the_fisheye_domain_are_masked():
    cam = FisheyeCamera(torch.tensor([[20.0, 0.0, 50.0], [0.0, 20.0, 40.0], [0.0, 0.0, 1.0]]),
                        torch.zeros(4), width=100, height=80, max_incidence=math.radians(90))
    tok = RayTokenizer(8, FT)
    out = tok(torch.randn(B, 8, 8, 10), cam, SE3.identity((B,)))
    assert out.mask is not None and out.mask.shape == (B, 80) and not out.mask.all() and out.mask.any()


def test_one_tokenizer_per_view():
    cams = three_cameras(torch.float32)
    maps = feature_maps(torch.float32)
    toks = [RayTokenizer(8, FT) for _ in range(3)]
    M = SE3.identity((B,))
    out = tokenize_views([(m, c, M) for m, c in zip(maps, cams)], toks)
    assert out.num_tokens == 25
    torch.testing.assert_close(out.features[:, :9], toks[0](maps[0], cams[0], M).features)
    torch.testing.assert_close(out.features[:, 9:21], toks[1](maps[1], cams[1], M).features)
    same = toks[0].forward_views([(m, c, M) for m, c in zip(maps, cams)])
    assert same.num_tokens == 25
    with pytest.raises(ValueError, match="tokenizers for 3 views"):
        tokenize_views([(m, c, M) for m, c in zip(maps, cams)], toks[:2])
    with pytest.raises(ValueError, match="at least one"):
        tokenize_views([], toks[0])
    with pytest.raises(ValueError, match="triple"):
        tokenize_views([(maps[0], cams[0])], toks[0])


def test_ray_tokenizer_bad_inputs():
    tok = RayTokenizer(8, FT)
    pin = three_cameras(torch.float32)[0]
    fmap = torch.randn(B, 8, 3, 3)
    M = SE3.identity((B,))
    with pytest.raises(ValueError, match=r"feature_map must have shape \(\*B, 8, H', W'\)"):
        tok(torch.randn(B, 7, 3, 3), pin, M)
    with pytest.raises(TypeError, match="feature_map"):
        tok(fmap.to(torch.int64), pin, M)
    with pytest.raises(TypeError, match="camera"):
        tok(fmap, "pinhole", M)
    nan = M.as_matrix().clone()
    nan[1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="extrinsics: expected finite values"):
        tok(fmap, pin, nan)
    with pytest.raises(ValueError, match="does not broadcast"):
        tok(torch.randn(2, 8, 3, 3), pin, SE3.identity((2,)))
    with pytest.raises(ValueError, match="more dimensions"):
        tok(fmap, pin, SE3.identity((2, B)))
    with pytest.raises(ValueError, match="in_channels"):
        RayTokenizer(0, FT)
    with pytest.raises(TypeError, match="feature_type"):
        RayTokenizer(8, 12)
    mirrored, _ = pin.flip(horizontal=True)
    with pytest.raises(ValueError, match="mirrored"):
        tok(fmap, mirrored, M)


@settings(max_examples=100)
@given(dtypes(), se3_elements(batch_shape=st.sampled_from([(), (B,)])), st.integers(0, 2**31 - 1))
def test_pose_tokenizer_is_equivariant(dtype, g, seed):
    torch.manual_seed(seed)
    tok = PoseTokenizer(2, FT).to(dtype)
    gen = torch.Generator().manual_seed(seed)
    pose = SE3.random((B,), generator=gen, translation_scale=2.0, dtype=dtype)
    state = torch.randn(B, 2, generator=gen, dtype=torch.float64).to(dtype)
    assert_equivariant(tok, (pose, state), (left_multiply_poses, None), transform_tokens, g=g)


def test_pose_tokenizer_token():
    tok = PoseTokenizer(3, FT).double()
    pose = SE3.random((B,), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    state = torch.randn(B, 3, dtype=torch.float64)
    out = tok(pose, state)
    assert out.features.shape == (B, 1, FT.dim) and out.poses.shape == (B, 1)
    torch.testing.assert_close(out.features[:, 0], tok.linear(state))
    torch.testing.assert_close(out.poses.rotation[:, 0], pose.rotation)
    torch.testing.assert_close(out.poses.translation[:, 0], pose.translation)
    # a state without batch dims broadcasts over the poses; a 4x4 pose works
    assert tok(pose.as_matrix(), state[0]).features.shape == (B, 1, FT.dim)
    # no state: a learned constant
    const = PoseTokenizer(0, FT)
    c = const(SE3.identity((B,)))
    assert c.features.shape == (B, 1, FT.dim)
    c.features.sum().backward()
    assert const.constant.grad is not None


def test_pose_tokenizer_bad_inputs():
    tok = PoseTokenizer(2, FT)
    pose = SE3.identity((B,))
    with pytest.raises(ValueError, match="state is required"):
        tok(pose)
    with pytest.raises(ValueError, match=r"state must have shape \(\*B, 2\)"):
        tok(pose, torch.zeros(B, 3))
    with pytest.raises(ValueError, match="does not broadcast"):
        tok(pose, torch.zeros(B + 1, 2))
    bad = pose.as_matrix().clone()
    bad[0, 2, 3] = float("inf")
    with pytest.raises(ValueError, match="pose: expected finite values"):
        tok(bad, torch.zeros(B, 2))
    with pytest.raises(ValueError, match="state_dim"):
        PoseTokenizer(-1, FT)
    with pytest.raises(ValueError, match="state: expected None"):
        PoseTokenizer(0, FT)(pose, torch.zeros(B, 2))


def test_tutorial_snippets_run():
    """The code blocks of docs/tutorials/pixels_to_tokens.rst run in order (the docs build does not execute them)."""
    import re
    from pathlib import Path

    src = (Path(__file__).resolve().parents[1] / "docs" / "tutorials" / "pixels_to_tokens.rst").read_text()
    blocks = re.findall(r"\.\. code-block:: python\n\n((?:   .*\n|\n)+)", src)
    assert len(blocks) >= 7
    code = "\n".join("\n".join(line[3:] for line in b.splitlines()) for b in blocks)
    namespace: dict = {}
    exec(compile(code, "pixels_to_tokens.rst", "exec"), namespace)  # noqa: S102
    assert namespace["tokens"].features.shape == (4, 19, 64)
    # every cell centre of the wrist view lies inside its image (the tokenizer's cell geometry fits it)
    wrist = namespace["wrist"]
    centres = namespace["cell_centers"](72, 96, 3, 3, stride=namespace["stride"], offset=namespace["offset"])
    assert bool(wrist.in_image(centres).all())
    assert namespace["report"].passed
