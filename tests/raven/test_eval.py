"""Closed-loop evaluation: statistics, the world-frame wrapper, viewpoint perturbation, an eval smoke test."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3
from geotok.testing import strategies as gst
from raven.eval.stats import PairedComparison, SuccessRate, wilson_interval
from raven.eval.video import draw_trajectory, project_targets
from raven.sim.viewpoint import ViewpointRange, optical_axis_pivot, orbit_pose
from raven.sim.world_frame import random_world_transform, transform_action, transform_observation


# ------------------------------------------------------------------ statistics
@pytest.mark.parametrize(
    "successes,trials,expected",
    [(5, 10, (0.2366, 0.7634)), (0, 10, (0.0, 0.2775)), (10, 10, (0.7225, 1.0)), (45, 50, (0.7864, 0.9565))],
)
def test_wilson_interval_matches_published_values(successes, trials, expected):
    low, high = wilson_interval(successes, trials)
    assert low == pytest.approx(expected[0], abs=5e-4)
    assert high == pytest.approx(expected[1], abs=5e-4)


@pytest.mark.parametrize("trials", [1, 2, 7, 10, 20, 50, 333])
def test_wilson_interval_is_exact_at_zero_and_all_successes(trials):
    assert wilson_interval(0, trials)[0] == 0.0  # not 1e-17 above the rate: error bars stay non-negative
    assert wilson_interval(trials, trials)[1] == 1.0


def test_wilson_interval_contains_rate_and_shrinks():
    wide = wilson_interval(7, 10)
    narrow = wilson_interval(70, 100)
    assert wide[0] < 0.7 < wide[1] and narrow[0] < 0.7 < narrow[1]
    assert narrow[1] - narrow[0] < wide[1] - wide[0]


@pytest.mark.parametrize("args", [(1, 0), (-1, 5), (6, 5)])
def test_wilson_interval_rejects_bad_counts(args):
    with pytest.raises(ValueError, match="trials|successes"):
        wilson_interval(*args)


def test_success_rate_from_outcomes():
    rate = SuccessRate.from_outcomes([True, False, True, True])
    assert rate.successes == 3 and rate.trials == 4 and rate.rate == 0.75
    assert json.loads(json.dumps(rate.to_dict()))["rate"] == 0.75
    assert "75%" in str(rate)


def test_paired_comparison_is_the_exact_mcnemar_test():
    # 10 episodes solved by a only, 4 by b only, 30 by both, 6 by neither: p = 2 * P(Binomial(14, 1/2) <= 4)
    a = [True] * 10 + [False] * 4 + [True] * 30 + [False] * 6
    b = [False] * 10 + [True] * 4 + [True] * 30 + [False] * 6
    result = PairedComparison.from_outcomes(a, b)
    expected = 2 * sum(math.comb(14, k) for k in range(5)) / 2**14
    assert (result.only_a, result.only_b) == (10, 4) and result.p_value == pytest.approx(expected, rel=1e-12)
    assert PairedComparison.from_outcomes(b, a).p_value == pytest.approx(expected, rel=1e-12)  # symmetric
    assert PairedComparison.from_outcomes([True, False], [True, False]) == PairedComparison(0, 0, 1.0)
    assert PairedComparison.from_outcomes([True] * 8, [False] * 8).p_value == pytest.approx(2 / 2**8)
    assert "10 against 4" in str(result)
    with pytest.raises(ValueError, match="outcomes_a and outcomes_b must pair up"):
        PairedComparison.from_outcomes([True], [True, False])


# ------------------------------------------------------------------ projection for the video overlay
def test_project_targets_inverts_backprojection():
    """Pixels back-projected to world points (numpy, independent of geotok) project back onto themselves."""
    rng = np.random.default_rng(0)
    K = np.array([[100.0, 0, 41.5], [0, 100.0, 41.5], [0, 0, 1]])
    T = random_world_transform(rng, 2.0)
    camera = {"rgb": np.zeros((84, 84, 3), np.uint8), "intrinsics": K, "extrinsics": T, "model": "pinhole",
              "distortion": None}
    pixels = rng.uniform(0, 83, size=(20, 2))
    depth = rng.uniform(0.5, 3.0, size=20)
    rays = np.linalg.solve(K, np.c_[pixels, np.ones(20)].T).T * depth[:, None]
    world = rays @ T[:3, :3].T + T[:3, 3]
    projected, visible = project_targets(world, camera)
    assert visible.all() and projected.dtype == np.float64
    np.testing.assert_allclose(projected, pixels, atol=1e-9)
    behind = T[:3, 3] - T[:3, 2]  # one metre behind the camera
    assert not project_targets(behind[None], camera)[1][0]


def test_project_targets_uses_the_camera_model():
    """A fisheye camera projects through its lens: the pixel lies at theta_d(theta) from the principal point."""
    K = np.array([[80.0, 0, 47.5], [0, 80.0, 35.5], [0, 0, 1]])
    k = np.array([0.05, -0.01, 0.002, -0.0003])
    camera = {"rgb": np.zeros((72, 96, 3), np.uint8), "intrinsics": K, "extrinsics": np.eye(4), "model": "fisheye",
              "distortion": k}
    theta = 0.6  # incidence angle of a point in the x-z plane
    point = np.array([[np.sin(theta), 0.0, np.cos(theta)]])
    (u, v), = project_targets(point, camera)[0]
    theta_d = theta * (1 + k[0] * theta**2 + k[1] * theta**4 + k[2] * theta**6 + k[3] * theta**8)
    np.testing.assert_allclose([u, v], [47.5 + 80.0 * theta_d, 35.5], atol=1e-9)


def test_draw_trajectory_marks_pixels():
    image = np.zeros((8, 8, 3), np.uint8)
    out = draw_trajectory(image, np.array([[1.0, 1.0], [6.0, 6.0]]), np.array([True, True]), scale=4)
    assert out.shape == (32, 32, 3) and out.any()


# ------------------------------------------------------------------ world-frame change (pure functions)
def _fake_obs(rng):
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return {
        "cameras": {"cam": {"rgb": np.zeros((4, 4, 3), np.uint8), "intrinsics": np.eye(3),
                            "extrinsics": random_world_transform(rng), "model": "pinhole", "distortion": None}},
        "robots": {"robot0": {"eef_pos": rng.normal(size=3), "eef_quat_wxyz": quat, "gripper": np.array([0.01, -0.01])}},
    }


def test_transform_observation_moves_poses_only():
    rng = np.random.default_rng(1)
    obs = _fake_obs(rng)
    g = random_world_transform(rng, 5.0)
    moved = transform_observation(obs, g)
    np.testing.assert_allclose(moved["cameras"]["cam"]["extrinsics"], g @ obs["cameras"]["cam"]["extrinsics"])
    np.testing.assert_allclose(moved["robots"]["robot0"]["eef_pos"], g[:3, :3] @ obs["robots"]["robot0"]["eef_pos"] + g[:3, 3])
    np.testing.assert_array_equal(moved["robots"]["robot0"]["gripper"], obs["robots"]["robot0"]["gripper"])
    back = transform_observation(moved, np.linalg.inv(g))
    np.testing.assert_allclose(back["cameras"]["cam"]["extrinsics"], obs["cameras"]["cam"]["extrinsics"], atol=1e-12)
    q0, q1 = obs["robots"]["robot0"]["eef_quat_wxyz"], back["robots"]["robot0"]["eef_quat_wxyz"]
    assert min(np.abs(q0 - q1).max(), np.abs(q0 + q1).max()) < 1e-12


@settings(max_examples=20, deadline=None)
@given(g=gst.se3_elements(dtype=torch.float64, max_translation=10.0), seed=st.integers(0, 2**16))
def test_transform_observation_is_one_action_on_steps_and_batches(g, seed):
    """The same g moves a numpy step and a (B, ...) tensor batch alike (the evaluation's and the tests' inputs),
    as an action: positions R p + t, extrinsics g M, orientations R_g R; and (g2 g1) acts as g2 after g1."""
    rng = np.random.default_rng(seed)
    steps = [_fake_obs(rng) for _ in range(3)]
    stack = lambda get: torch.as_tensor(np.stack([get(s) for s in steps]))  # noqa: E731
    batch = {"cameras": {"cam": {k: stack(lambda s, k=k: s["cameras"]["cam"][k]) for k in ("rgb", "intrinsics", "extrinsics")}},
             "robots": {"robot0": {k: stack(lambda s, k=k: s["robots"]["robot0"][k]) for k in ("eef_pos", "eef_quat_wxyz", "gripper")}}}
    moved = transform_observation(batch, g)
    R, t, G = g.rotation.numpy(), g.translation.numpy(), g.as_matrix().numpy()
    scale = 1e-12 * (1 + np.abs(t).max())
    for i, step in enumerate(steps):
        one = transform_observation(step, G)  # numpy in, numpy out
        cam, rob = one["cameras"]["cam"], one["robots"]["robot0"]
        np.testing.assert_allclose(cam["extrinsics"], G @ step["cameras"]["cam"]["extrinsics"], rtol=0, atol=scale)
        np.testing.assert_allclose(rob["eef_pos"], R @ step["robots"]["robot0"]["eef_pos"] + t, rtol=0, atol=scale)
        R_before = SE3.from_pos_quat_wxyz(torch.zeros(3, dtype=torch.float64), torch.as_tensor(step["robots"]["robot0"]["eef_quat_wxyz"])).rotation
        R_after = SE3.from_pos_quat_wxyz(torch.zeros(3, dtype=torch.float64), torch.as_tensor(rob["eef_quat_wxyz"])).rotation
        np.testing.assert_allclose(R_after.numpy(), R @ R_before.numpy(), rtol=0, atol=1e-12)
        assert rob["eef_quat_wxyz"][0] >= 0 and cam["rgb"] is not step["cameras"]["cam"]["rgb"]
        np.testing.assert_array_equal(cam["intrinsics"], step["cameras"]["cam"]["intrinsics"])
        for k in ("extrinsics",):
            np.testing.assert_allclose(moved["cameras"]["cam"][k][i].numpy(), cam[k], rtol=0, atol=scale)
        for k in ("eef_pos", "eef_quat_wxyz", "gripper"):
            np.testing.assert_allclose(moved["robots"]["robot0"][k][i].numpy(), rob[k], rtol=0, atol=scale)
    assert isinstance(moved["cameras"]["cam"]["extrinsics"], torch.Tensor)
    g2 = SE3.random((), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    twice = transform_observation(transform_observation(batch, g), g2)
    once = transform_observation(batch, g2 @ g)
    torch.testing.assert_close(twice["robots"]["robot0"]["eef_pos"], once["robots"]["robot0"]["eef_pos"], rtol=0,
                               atol=1e-10 * (1 + float(np.abs(t).max())))
    torch.testing.assert_close(twice["cameras"]["cam"]["extrinsics"], once["cameras"]["cam"]["extrinsics"], rtol=0,
                               atol=1e-10 * (1 + float(np.abs(t).max())))


def test_transform_action_round_trip_and_validation():
    rng = np.random.default_rng(2)
    g = random_world_transform(rng)
    action = {"robot0": {"target_pos": np.array([0.1, 0.2, 0.9]), "target_quat_wxyz": np.array([1.0, 0, 0, 0]), "gripper": np.array([1.0])}}
    back = transform_action(transform_action(action, g), np.linalg.inv(g))
    np.testing.assert_allclose(back["robot0"]["target_pos"], action["robot0"]["target_pos"], atol=1e-12)
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match=r"g: expected a \(4, 4\) rigid transform"):
        transform_action(action, bad)
    with pytest.raises(ValueError, match=r"g: expected a \(4, 4\) rigid transform, got shape \(3, 3\)"):
        transform_action(action, np.eye(3))


# ------------------------------------------------------------------ viewpoint orbit (pure functions)
def test_orbit_pose_keeps_the_pivot_on_the_optical_axis():
    rng = np.random.default_rng(3)
    eye = np.array([1.0, 0.0, 1.4])
    pivot = np.array([0.0, 0.0, 0.8])
    z = (pivot - eye) / np.linalg.norm(pivot - eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.c_[x, np.cross(z, x), z]
    T[:3, 3] = eye
    np.testing.assert_allclose(optical_axis_pivot(T, 0.8), pivot, atol=1e-12)
    np.testing.assert_allclose(orbit_pose(T, pivot, 0.0, 0.0), T, atol=1e-12)
    for _ in range(10):
        yaw, pitch = ViewpointRange().sample(rng)
        assert abs(yaw) <= math.radians(40) and abs(pitch) <= math.radians(20)
        new = orbit_pose(T, pivot, yaw, pitch)
        R = new[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert np.linalg.norm(new[:3, 3] - pivot) == pytest.approx(np.linalg.norm(eye - pivot))
        np.testing.assert_allclose(optical_axis_pivot(new, 0.8), pivot, atol=1e-9)


# ------------------------------------------------------------------ an episode records its viewpoint
class _StillEnv:
    """Two steps of a task that never succeeds; frames are never rendered."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)

    def reset(self, seed):
        return _fake_obs(self.rng)

    def step(self, action, render=True):
        return _fake_obs(self.rng), 0.0, False, {"success": False}


class _StillPolicy:
    def reset(self) -> None:
        pass

    def select_action(self, obs):
        return {}


def test_episode_records_the_viewpoint_its_perturber_drew_from_the_seed():
    from raven.eval.rollout import run_episode

    def perturber(env, rng):  # as raven.sim.viewpoint draws: yaw, then pitch, from the episode's rng
        return ViewpointRange().sample(rng)

    result = run_episode(_StillEnv(), _StillPolicy(), seed=100014, max_steps=2, perturber=perturber)
    yaw, pitch = ViewpointRange().sample(np.random.default_rng(100014))
    assert result.extra["viewpoint"] == pytest.approx({"yaw_deg": math.degrees(yaw), "pitch_deg": math.degrees(pitch)})
    nominal = run_episode(_StillEnv(), _StillPolicy(), seed=100014, max_steps=2)
    assert "viewpoint" not in nominal.extra and nominal.steps == 2


def test_episode_records_where_the_object_ended_seen_from_its_goal():
    from raven.eval.rollout import run_episode

    class _GoalEnv(_StillEnv):
        def object_goal_offset(self):
            return {"offset_m": [0.01, -0.02, 0.03], "yaw_rad": 0.4}

    class _NoGoalEnv(_StillEnv):
        def object_goal_offset(self):
            return None

    result = run_episode(_GoalEnv(), _StillPolicy(), seed=3, max_steps=2)
    assert result.extra["object_to_goal"] == {"offset_m": [0.01, -0.02, 0.03], "yaw_rad": 0.4}
    assert "object_to_goal" not in run_episode(_NoGoalEnv(), _StillPolicy(), seed=3, max_steps=2).extra
    assert "object_to_goal" not in run_episode(_StillEnv(), _StillPolicy(), seed=3, max_steps=2).extra
