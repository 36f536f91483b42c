"""Camera parameters of the robosuite wrapper agree with what MuJoCo renders.

- projecting the cube's world position with the reported K and extrinsics lands inside the cube's pixels of a
  segmentation render (and on red pixels of the RGB image: the image orientation matches K), for agentview and
  the wrist camera, also after the arm moved (the wrist camera's extrinsics change every step);
- the rendered depth of the table agrees with the depth predicted by unprojecting every pixel centre with K and
  intersecting the table plane: integer pixel centres, principal point ((W - 1) / 2, (H - 1) / 2); robosuite's
  (W / 2, H / 2) is half a pixel off and fits measurably worse.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

import torch  # noqa: E402

from geotok.cameras import PinholeCamera  # noqa: E402
from geotok.groups import SE3, matrix_to_quat_wxyz  # noqa: E402
from raven.sim import cameras as C  # noqa: E402
from raven.sim.env import make  # noqa: E402

H, W = 72, 96  # not square: catches a swapped height / width


@pytest.fixture(scope="module")
def env():
    e = make("Lift", robots="Panda", cameras=["agentview", "robot0_eye_in_hand"], height=H, width=W, seed=0)
    yield e
    e.close()


def _project(points, K, E, width=W, height=H):
    """geotok's projection of world points with the reported parameters: ``(uv (..., 2), depth (...))``."""
    lens = PinholeCamera(torch.as_tensor(np.asarray(K, dtype=np.float64)), width=width, height=height)
    x = SE3.from_matrix(torch.as_tensor(np.asarray(E, dtype=np.float64))).inverse().transform_points(
        torch.as_tensor(np.asarray(points, dtype=np.float64)))
    return lens.project(x)[0].numpy(), x[..., 2].numpy()


def _cube_geoms(env) -> list[int]:
    m = env.sim.model
    return [i for i in range(m.ngeom) if m.body_id2name(m.geom_bodyid[i]) == env.env.cube.root_body]


def _check_projection(env, obs, camera: str) -> None:
    cam = obs["cameras"][camera]
    cube = np.array(env.sim.data.body_xpos[env.env.cube_body_id])
    (u, v), depth = _project(cube, cam["intrinsics"], cam["extrinsics"])
    assert depth > 0.05, f"{camera}: the cube is behind the camera"
    seg = C.render_segmentation(env.sim, camera, H, W)
    mask = np.isin(seg, _cube_geoms(env))
    assert mask.sum() >= 10, f"{camera}: cube not visible ({mask.sum()} px)"
    i, j = int(round(v)), int(round(u))
    assert 0 <= i < H and 0 <= j < W, f"{camera}: cube projects outside the image at {(u, v)}"
    assert mask[i, j], f"{camera}: the cube's centre projects to pixel (row {i}, col {j}) outside its mask"
    # centre of the projected point close to the silhouette's centroid (perspective: allow ~1.5 px)
    rows, cols = np.nonzero(mask)
    assert abs(cols.mean() - u) < 1.5 and abs(rows.mean() - v) < 1.5, (camera, (u, v), (cols.mean(), rows.mean()))
    # the RGB image has the same orientation: the cube (red) is where the mask is
    rgb = cam["rgb"].astype(float)
    redness = rgb[..., 0] - 0.5 * (rgb[..., 1] + rgb[..., 2])
    assert redness[mask].mean() > redness[~mask].mean() + 40, f"{camera}: RGB not aligned with the segmentation"


def test_intrinsics_formula_and_principal_point(env):
    sim = env.sim
    from robosuite.utils.camera_utils import get_camera_extrinsic_matrix, get_camera_intrinsic_matrix

    for name in env.camera_names:
        K = C.camera_intrinsics(sim, name, H, W)
        fovy = sim.model.cam_fovy[sim.model.camera_name2id(name)]
        f = 0.5 * H / np.tan(np.deg2rad(fovy) / 2)
        np.testing.assert_allclose(K, [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]], atol=1e-12)
        # robosuite's K differs only by the half-pixel principal point
        K_rs = get_camera_intrinsic_matrix(sim, name, H, W)
        np.testing.assert_allclose(K_rs - K, [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]], atol=1e-12)
        # extrinsics: robosuite's OpenCV-convention camera-to-world, not flipped again
        T = C.camera_extrinsics(sim, name)
        np.testing.assert_allclose(T, get_camera_extrinsic_matrix(sim, name), atol=1e-12)
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    # agentview looks toward the table (OpenCV z forward: down-ish and toward +x); its y axis points down-ish
    T = C.camera_extrinsics(sim, "agentview")
    assert T[2, 2] < -0.3 and T[2, 1] < -0.3


def test_projection_hits_the_cube_both_cameras(env):
    obs = env.reset(seed=3)
    for cam in env.camera_names:
        _check_projection(env, obs, cam)


def test_projection_after_the_arm_moved(env):
    obs = env.reset(seed=5)
    T_wrist0 = obs["cameras"]["robot0_eye_in_hand"]["extrinsics"].copy()
    T_agent0 = obs["cameras"]["agentview"]["extrinsics"].copy()
    pos, rot = env.eef_pose()
    cube = np.array(env.sim.data.body_xpos[env.env.cube_body_id])
    # move sideways and lower, turning the wrist: the cube stays in the wrist camera's view
    target = pos + np.array([0.05, 0.04, -0.06])
    c, s = np.cos(0.4), np.sin(0.4)
    target_rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ rot
    action = {"robot0": {"target_pos": target, "target_quat_wxyz": matrix_to_quat_wxyz(torch.as_tensor(target_rot)).numpy(), "gripper": [-1.0]}}
    for _ in range(25):
        obs, *_ = env.step(action)
    T_wrist = obs["cameras"]["robot0_eye_in_hand"]["extrinsics"]
    assert np.linalg.norm(T_wrist[:3, 3] - T_wrist0[:3, 3]) > 0.05, "the wrist camera did not move"
    np.testing.assert_allclose(obs["cameras"]["agentview"]["extrinsics"], T_agent0, atol=1e-12)
    # the cube settles onto the table after the reset but is not pushed
    assert np.linalg.norm(np.array(env.sim.data.body_xpos[env.env.cube_body_id])[:2] - cube[:2]) < 0.005
    for cam in env.camera_names:
        _check_projection(env, obs, cam)


def _table_depth_error(env, camera: str, K: np.ndarray) -> float:
    from robosuite.utils.camera_utils import get_real_depth_map

    sim = env.sim
    _, depth = sim.render(camera_name=camera, height=H, width=W, depth=True)
    depth = get_real_depth_map(sim, depth[::-1])  # z-depth, OpenCV orientation
    seg = C.render_segmentation(sim, camera, H, W)
    m = sim.model
    table = [i for i in range(m.ngeom) if (m.geom_id2name(i) or "").startswith("table") and m.geom_size[i][2] < 0.1]
    top = max(sim.data.geom_xpos[i][2] + m.geom_size[i][2] for i in table)
    mask = np.isin(seg, table)
    T = C.camera_extrinsics(sim, camera)
    v, u = np.nonzero(mask)
    rays = np.linalg.solve(K, np.stack([u, v, np.ones_like(u)]).astype(float))  # camera frame, z = 1
    dirs = T[:3, :3] @ rays
    s = (top - T[2, 3]) / dirs[2]  # ray parameter = z-depth (rays have z = 1)
    return float(np.median(np.abs(s - depth[v, u])))


def test_principal_point_half_pixel_convention(env):
    env.reset(seed=0)
    # measured here: median error ~1e-6 m (agentview) / ~2e-7 m (wrist) with our K, ~4e-3 / ~5e-4 m half a pixel off
    for cam in env.camera_names:
        K = C.camera_intrinsics(env.sim, cam, H, W)
        K_off = K.copy()
        K_off[:2, 2] += 0.5  # robosuite's convention
        err, err_off = _table_depth_error(env, cam, K), _table_depth_error(env, cam, K_off)
        assert err < 1e-4, (cam, err)
        assert err < 0.1 * err_off, (cam, err, err_off)


def test_frame_roughness_flags_noise_only(env):
    obs = env.reset(seed=0)
    for cam in env.camera_names:
        assert not C.is_corrupted_frame(obs["cameras"][cam]["rgb"])
    noise = np.random.default_rng(0).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    assert C.is_corrupted_frame(noise)
    with pytest.raises(ValueError, match="rgb"):
        C.frame_roughness(np.zeros((4, 4)))


def test_bad_arguments(env):
    with pytest.raises(ValueError, match="camera_name"):
        C.camera_intrinsics(env.sim, "no_such_camera", H, W)
    with pytest.raises(ValueError, match="height"):
        C.camera_intrinsics(env.sim, "agentview", 0, W)
    with pytest.raises(TypeError, match="width"):
        C.camera_intrinsics(env.sim, "agentview", H, 84.0)


# ---------------------------------------------------------------------- properties (no simulator)
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from geotok.testing import assert_invariant, transform_points  # noqa: E402
from geotok.testing import strategies as gst  # noqa: E402


def _pose_matrix_action(g, T):
    """The global action on camera-to-world matrices: ``T -> g T``."""
    return g.as_matrix().to(T.dtype) @ T


@settings(max_examples=50)
@given(g=gst.se3_elements(), cam=gst.se3_elements(max_translation=2.0), seed=gst.seeds())
def test_projection_is_invariant_to_a_global_rigid_motion(g, cam, seed):
    rng = np.random.default_rng(seed)
    K = np.array([[rng.uniform(40, 300), 0, rng.uniform(10, 100)], [0, rng.uniform(40, 300), rng.uniform(10, 100)],
                  [0, 0, 1]])
    T = cam.as_matrix().numpy()
    # points in front of the camera (depth 0.2 .. 5), expressed in the world
    local = np.column_stack([rng.uniform(-1, 1, 8), rng.uniform(-1, 1, 8), rng.uniform(0.2, 5.0, 8)])
    points = local @ T[:3, :3].T + T[:3, 3]

    def project(x, T_):
        uv, depth = _project(x.numpy(), K, T_.numpy(), width=200, height=200)
        return torch.from_numpy(np.concatenate([uv, depth[:, None]], axis=1))

    assert_invariant(project, (torch.from_numpy(points), torch.from_numpy(T)), (transform_points, _pose_matrix_action),
                     g=g, rtol=1e-9, atol=1e-7)
    uv, depth = _project(points, K, T, width=200, height=200)
    np.testing.assert_allclose(depth, local[:, 2], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(uv, (local[:, :2] / local[:, 2:]) * K.diagonal()[:2] + K[:2, 2], rtol=1e-9, atol=1e-7)


@given(st.integers(min_value=1, max_value=64), st.integers(min_value=1, max_value=64))
def test_noise_frames_are_flagged_and_smooth_ones_not(h, w):
    rng = np.random.default_rng(h * 100 + w)
    yy, xx = np.mgrid[0:h, 0:w]
    smooth = np.stack([(xx * 2) % 256, (yy * 3) % 256, np.full_like(xx, 128)], axis=-1).astype(np.uint8)
    assert not C.is_corrupted_frame(smooth)
    if h * w >= 16:
        noise = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
        assert C.is_corrupted_frame(noise)
