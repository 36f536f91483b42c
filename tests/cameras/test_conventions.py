"""OpenGL/MuJoCo <-> OpenCV camera-frame conversions, checked against MuJoCo and robosuite."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given

from geotok.cameras import PinholeCamera, mujoco_to_opencv_pose, opencv_to_opengl_pose, opengl_to_opencv_pose
from geotok.cameras.conventions import opengl_to_opencv_points
from geotok.groups import SE3
from geotok.testing import assert_equivariant, left_multiply_poses
from geotok.testing.strategies import se3_elements

XML = """
<mujoco>
  <worldbody>
    <body name="b" pos="0.3 -0.2 0.1" euler="0.3 -0.5 1.1">
      <camera name="cam" pos="-1 0 0.5" xyaxes="0 -1 0 0 0 1" fovy="45"/>
    </body>
    <camera name="fixed" pos="-1 0 0.5" xyaxes="0 -1 0 0 0 1" fovy="45"/>
  </worldbody>
</mujoco>
"""


@given(se3_elements())
def test_se3_and_matrix_forms_agree_and_are_involutions(T):
    cv = opengl_to_opencv_pose(T)
    cv_m = opengl_to_opencv_pose(T.as_matrix())
    torch.testing.assert_close(cv.as_matrix(), cv_m, atol=1e-12, rtol=0)
    expected = T.as_matrix() @ torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(cv_m, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(opencv_to_opengl_pose(cv).as_matrix(), T.as_matrix(), atol=0, rtol=0)
    # the camera centre does not move; the result is a proper rigid transform
    torch.testing.assert_close(cv.translation, T.translation)
    SE3(cv.rotation, cv.translation)


def test_conversion_commutes_with_the_global_action():
    T = SE3.random((4,), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert_equivariant(opengl_to_opencv_pose, (T,), left_multiply_poses, left_multiply_poses, g_shape=(4,))


def test_opengl_points():
    p = torch.tensor([[0.1, 0.2, -3.0]], dtype=torch.float64)
    torch.testing.assert_close(opengl_to_opencv_points(p), torch.tensor([[0.1, -0.2, 3.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="points"):
        opengl_to_opencv_points(torch.zeros(3, 2))


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"pose: expected an SE3 or a tensor of shape \(\.\.\., 4, 4\)"):
        opengl_to_opencv_pose(torch.zeros(3, 3))
    with pytest.raises(TypeError, match="pose"):
        opengl_to_opencv_pose(np.eye(4))


def test_mujoco_camera_looks_down_minus_z_and_robosuite_is_already_opencv():
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "fixed")
    T_gl = torch.eye(4, dtype=torch.float64)
    T_gl[:3, :3] = torch.from_numpy(data.cam_xmat[cid].reshape(3, 3).copy())
    T_gl[:3, 3] = torch.from_numpy(data.cam_xpos[cid].copy())
    T_cv = SE3.from_matrix(mujoco_to_opencv_pose(T_gl))
    # the camera looks along world +x; its right is world -y and its up world +z
    world = torch.tensor([[1.0, 0.0, 0.5], [1.0, 0.0, 0.7], [1.0, -0.2, 0.5]], dtype=torch.float64)
    cam_pts = T_cv.inverse().transform_points(world)
    torch.testing.assert_close(cam_pts[0], torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64), atol=1e-12, rtol=0)
    assert cam_pts[1, 1] < 0  # up in the world is -y (towards the top row) in OpenCV
    assert cam_pts[2, 0] > 0  # right of the camera is +x
    cam = PinholeCamera(fx=100.0, fy=100.0, cx=41.5, cy=41.5, width=84, height=84)
    px, valid = cam.project(cam_pts)
    assert valid.all() and px[1, 1] < 41.5 and px[2, 0] > 41.5

    pytest.importorskip("robosuite")
    from robosuite.utils.binding_utils import MjSim
    from robosuite.utils.camera_utils import get_camera_extrinsic_matrix

    sim = MjSim.from_xml_string(XML)
    sim.forward()
    for name in ("cam", "fixed"):
        cid = sim.model.camera_name2id(name)
        raw = torch.eye(4, dtype=torch.float64)
        raw[:3, :3] = torch.from_numpy(np.array(sim.data.cam_xmat[cid]).reshape(3, 3))
        raw[:3, 3] = torch.from_numpy(np.array(sim.data.cam_xpos[cid]))
        robosuite_T = torch.from_numpy(np.asarray(get_camera_extrinsic_matrix(sim, name), dtype=np.float64))
        # robosuite already applies the OpenGL -> OpenCV correction: converting again would be wrong
        torch.testing.assert_close(robosuite_T, mujoco_to_opencv_pose(raw), atol=1e-12, rtol=0)
        assert not torch.allclose(mujoco_to_opencv_pose(robosuite_T), robosuite_T)
