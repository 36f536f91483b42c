"""raven.sim.replay without a simulator: OSC commands to absolute targets, and its rotation conversions.

The replay of whole demonstrations (which needs robosuite) is tested in ``test_robomimic_import.py`` and
``test_robosuite_native_import.py``; here, the geometry: the targets against an independent oracle (scipy), their
equivariance under a change of world frame, and geotok's conversions at the numpy boundary against the scipy
conversions they replaced.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geotok.testing import strategies as gst
from raven.sim import replay
from raven.sim.replay import osc_targets_from_commands

#: controller inputs in [-1, 1] (what a demonstration stores; the default scaling clips them there)
commands = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=6, max_size=6).map(np.array)
poses = gst.se3_elements(max_translation=10.0)


def _pose(g) -> tuple[np.ndarray, np.ndarray]:
    return g.translation.numpy(), g.rotation.numpy()


@settings(max_examples=50, deadline=None)
@given(pose=poses, frame=poses, cmd=commands)
def test_osc_targets_match_the_formula(pose, frame, cmd):
    """Delta mode: ``p + R_B dp`` and ``R_B exp(dw) R_B^T R_t`` (scipy's rotation vectors as the oracle)."""
    (p, R), (fp, fR) = _pose(pose), _pose(frame)
    tp, tR = osc_targets_from_commands(cmd, p, R, fp, fR)
    np.testing.assert_allclose(tp, p + fR @ (cmd[:3] * 0.05), atol=1e-9)
    np.testing.assert_allclose(tR, fR @ Rotation.from_rotvec(cmd[3:] * 0.5).as_matrix() @ fR.T @ R, atol=1e-9)
    # absolute mode: the command is a pose in B
    ap, aR = osc_targets_from_commands(cmd, p, R, fp, fR, input_type="absolute")
    np.testing.assert_allclose(ap, fp + fR @ cmd[:3], atol=1e-9)
    np.testing.assert_allclose(aR, fR @ Rotation.from_rotvec(cmd[3:]).as_matrix(), atol=1e-9)
    # position-only commands keep the orientation
    pp, pR = osc_targets_from_commands(cmd[:3], p, R, fp, fR)
    np.testing.assert_allclose(pp, tp, atol=1e-12)
    np.testing.assert_array_equal(pR, R)


@settings(max_examples=50, deadline=None)
@given(pose=poses, frame=poses, g=poses, cmd=commands, input_type=st.sampled_from(["delta", "absolute"]),
       use_ori=st.booleans())
def test_osc_targets_move_with_the_world_frame(pose, frame, g, cmd, input_type, use_ori):
    """Moving the world by ``g`` moves the end effector and the controller frame ``B``: the targets move with them."""
    (p, R), (fp, fR), (gp, gR) = _pose(pose), _pose(frame), _pose(g)
    tp, tR = osc_targets_from_commands(cmd, p, R, fp, fR, input_type=input_type, use_ori=use_ori)
    mp, mR = osc_targets_from_commands(cmd, gR @ p + gp, gR @ R, gR @ fp + gp, gR @ fR, input_type=input_type,
                                       use_ori=use_ori)
    np.testing.assert_allclose(mp, gR @ tp + gp, atol=1e-9)
    np.testing.assert_allclose(mR, gR @ tR, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(R=gst.rotations(batch_shape=gst.batch_shapes(min_dims=1, max_dims=2)))
def test_quaternions_agree_with_the_scipy_conversion_they_replaced(R):
    """geotok's ``matrix_to_quat_wxyz`` at the numpy boundary equals scipy's ``w >= 0`` quaternions (up to sign at w = 0)."""
    R = R.numpy()
    q = replay._matrix_to_quat_wxyz(R)
    assert q.dtype == np.float64 and q.shape == R.shape[:-2] + (4,)
    ref = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()[:, [3, 0, 1, 2]].reshape(q.shape)
    ref = np.where(ref[..., :1] < 0, -ref, ref)
    assert np.all(q[..., 0] >= 0)
    # the same rotation, and the same representative wherever w is not 0 (a rotation by pi has two with w = 0)
    same = np.minimum(np.abs(q - ref).max(-1), np.abs(q + ref).max(-1))
    assert same.max() < 1e-9
    far_from_pi = ref[..., 0] > 1e-6
    np.testing.assert_allclose(q[far_from_pi], ref[far_from_pi], atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(w=gst.tensors(shape=gst.batch_shapes(min_dims=1, max_dims=2).map(lambda s: s + (3,)), scale=2.0))
def test_rotation_vectors_agree_with_scipy(w):
    """geotok's ``so3_exp`` at the numpy boundary equals scipy's ``from_rotvec`` (angles beyond pi included)."""
    w = w.numpy()
    R = replay._rotvec_to_matrix(w)
    assert R.dtype == np.float64 and R.shape == w.shape + (3,)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(R.shape), atol=1e-12)


def test_osc_target_errors():
    p, R = np.zeros(3), np.eye(3)
    with pytest.raises(ValueError, match=r"command: expected shape \(6,\) or \(3,\), got \(5,\)"):
        osc_targets_from_commands(np.zeros(5), p, R, p, R)
    with pytest.raises(ValueError, match="input_type: expected 'delta' or 'absolute', got 'velocity'"):
        osc_targets_from_commands(np.zeros(6), p, R, p, R, input_type="velocity")
