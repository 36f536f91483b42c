"""The synthetic task's poses: quaternions right at every angle, the half turn of its gripper frame included."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import quat_wxyz_to_matrix
from geotok.testing import strategies as gst
from raven.synthetic import _quat_wxyz, make_episode


def _matrix(q: np.ndarray) -> np.ndarray:
    return quat_wxyz_to_matrix(torch.from_numpy(q)).numpy()


@given(R=gst.rotations(kinds=("near_pi", "pi", "pi_axis", "haar")))
def test_quaternion_is_right_near_a_half_turn(R):
    """Back to the same rotation (to 1e-12) with ``w >= 0``, also within 1e-9 rad of pi and at pi exactly."""
    q = _quat_wxyz(R.numpy())
    assert q.dtype == np.float64 and q.shape == (4,)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(_matrix(q), R.numpy(), rtol=0, atol=1e-12)


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**16), randomize_world=st.booleans())
def test_episode_poses_match_the_rendered_wrist_camera(seed, randomize_world):
    """The gripper points down (a half turn about x, then a yaw): its stored quaternion is that rotation,
    which the wrist camera's extrinsics (gripper frame turned by 90 degrees about z) confirm."""
    observations, actions = make_episode(np.random.default_rng(seed), steps=3, size=8, randomize_world=randomize_world)
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # R_z(pi / 2)
    for obs, act in zip(observations, actions):
        R_eef = _matrix(obs["robots"]["robot0"]["eef_quat_wxyz"])
        np.testing.assert_allclose(R_eef @ quarter, obs["cameras"]["wrist"]["extrinsics"][:3, :3], atol=1e-12)
        R_target = _matrix(act["robot0"]["target_quat_wxyz"])
        assert np.arccos(np.clip((np.trace(R_eef.T @ R_target) - 1) / 2, -1, 1)) <= 0.1 + 1e-9  # yaw step <= 0.1 rad
