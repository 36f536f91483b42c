"""The safety filter: workspace box, per-step limits, stale / unsynchronised frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geotok.groups import SE3
from geotok.testing import assert_equivariant
from geotok.testing import strategies as gst
from raven.real.protocols import ArmCommand, ArmState, CameraFrame
from raven.real.safety import SafetyFilter, SafetyLimits, SafetyViolation

LIMITS = SafetyLimits(workspace_min=(-0.5, -0.4, 0.0), workspace_max=(0.5, 0.4, 0.6), max_translation_per_step=0.03,
                      max_rotation_per_step=0.2, stale_frame_timeout_s=0.3, sync_tolerance_s=0.05)
HUGE = SafetyLimits(workspace_min=(-1e7,) * 3, workspace_max=(1e7,) * 3, max_translation_per_step=0.05,
                    max_rotation_per_step=0.3)

SMOOTH_KINDS = ("haar", "near_identity", "identity")  # relative rotations with a unique geodesic


def state(pose: SE3) -> ArmState:
    return ArmState(pose=pose, gripper=np.array([0.0]), timestamp=0.0)


def matrix(p: SE3) -> np.ndarray:
    return p.as_matrix().detach().double().numpy()


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()))


def pose_in_box(rng: np.random.Generator, lim: SafetyLimits) -> SE3:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(lim.workspace_min, lim.workspace_max)
    return SE3.from_matrix(torch.from_numpy(m))


@given(current=gst.se3_elements(max_translation=1.0), delta=gst.se3_elements(max_translation=1.0),
       grip=st.floats(-3, 3))
def test_limits_always_hold(current, delta, grip):
    """For any current pose and target (rotations near identity and near pi included) the step is bounded."""
    target = current @ delta
    out, rep = SafetyFilter(LIMITS).filter(ArmCommand(target, grip), state(current))
    c, o = matrix(current), matrix(out.pose)
    assert np.linalg.norm(o[:3, 3] - c[:3, 3]) <= LIMITS.max_translation_per_step + 1e-12
    assert angle_between(c, o) <= LIMITS.max_rotation_per_step + 1e-9
    assert -1.0 <= out.gripper <= 1.0 and rep.gripper_clamped == (abs(grip) > 1)
    assert abs(np.linalg.det(o[:3, :3]) - 1) < 1e-9


@given(seed=gst.seeds(), scale=st.sampled_from([1e-4, 1e-2, 1.0, 10.0]))
def test_stays_in_box_and_keeps_the_direction(seed, scale):
    rng = np.random.default_rng(seed)
    current = pose_in_box(rng, LIMITS)
    target = SE3.from_matrix(torch.from_numpy(matrix(current) @ np.block(
        [[Rotation.from_rotvec(rng.normal(size=3) * scale).as_matrix(), rng.normal(size=(3, 1)) * scale],
         [np.zeros((1, 3)), np.ones((1, 1))]])))
    out, rep = SafetyFilter(LIMITS).filter(ArmCommand(target, 0.0), state(current))
    c, t, o = matrix(current), matrix(target), matrix(out.pose)
    lo, hi = np.array(LIMITS.workspace_min), np.array(LIMITS.workspace_max)
    assert np.all(o[:3, 3] >= lo - 1e-12) and np.all(o[:3, 3] <= hi + 1e-12)
    # the translation goes towards the box-clamped target, the rotation along the geodesic to the target
    want = np.clip(t[:3, 3], lo, hi) - c[:3, 3]
    got = o[:3, 3] - c[:3, 3]
    if np.linalg.norm(want) > 1e-9:
        cos = got @ want / (np.linalg.norm(got) * np.linalg.norm(want))
        assert cos > 1 - 1e-9
        assert np.linalg.norm(got) == pytest.approx(min(np.linalg.norm(want), LIMITS.max_translation_per_step))
    req = Rotation.from_matrix(c[:3, :3].T @ t[:3, :3]).as_rotvec()
    done = Rotation.from_matrix(c[:3, :3].T @ o[:3, :3]).as_rotvec()
    if 1e-6 < np.linalg.norm(req) < math.pi - 1e-6:
        np.testing.assert_allclose(done, req * min(1.0, LIMITS.max_rotation_per_step / np.linalg.norm(req)),
                                   atol=1e-9)
    assert rep.clamped_to_box == bool(np.any((t[:3, 3] < lo) | (t[:3, 3] > hi)))


@given(seed=gst.seeds())
def test_targets_within_limits_pass_unchanged(seed):
    rng = np.random.default_rng(seed)
    current = pose_in_box(rng, LIMITS)
    step = np.eye(4)
    step[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.03).as_matrix()
    step[:3, 3] = rng.normal(size=3) * 0.004
    t = matrix(current) @ step
    t[:3, 3] = np.clip(t[:3, 3], np.array(LIMITS.workspace_min) + 1e-3, np.array(LIMITS.workspace_max) - 1e-3)
    target = SE3.from_matrix(torch.from_numpy(t))
    out, rep = SafetyFilter(LIMITS).filter(ArmCommand(target, 0.5), state(current))
    if np.linalg.norm(t[:3, 3] - matrix(current)[:3, 3]) < LIMITS.max_translation_per_step:
        assert not rep.modified
        np.testing.assert_allclose(matrix(out.pose), t, atol=1e-12)
        assert out.gripper == 0.5


@given(g=gst.se3_elements(), current=gst.se3_elements(max_translation=1.0),
       delta=gst.se3_elements(max_translation=1.0, rotation_kinds=SMOOTH_KINDS))
def test_step_limits_are_equivariant(g, current, delta):
    """Without a box, limiting the step commutes with moving the whole scene: f(g T, g C) = g f(T, C)."""
    filt = SafetyFilter(HUGE)

    def limited(target: SE3, cur: SE3) -> SE3:
        return filt.filter(ArmCommand(target, 0.0), state(cur))[0].pose

    assert_equivariant(limited, (current @ delta, current), "poses", "poses", g=g)


def test_out_of_box_targets_are_clamped_and_an_outside_arm_moves_back():
    filt = SafetyFilter(LIMITS)
    current = SE3.from_matrix(torch.from_numpy(np.eye(4) + np.pad(np.array([[0.49], [0.0], [0.3]]), ((0, 1), (3, 0)))))
    far = SE3.from_matrix(torch.from_numpy(np.eye(4) + np.pad(np.array([[5.0], [0.0], [0.3]]), ((0, 1), (3, 0)))))
    out, rep = filt.filter(ArmCommand(far, 0.0), state(current))
    assert rep.clamped_to_box and matrix(out.pose)[0, 3] == pytest.approx(0.5)
    outside = SE3.from_matrix(torch.from_numpy(np.eye(4) + np.pad(np.array([[0.9], [0.0], [0.3]]), ((0, 1), (3, 0)))))
    out, rep = filt.filter(ArmCommand(outside, 0.0), state(outside))
    assert rep.clamped_to_box and rep.translation_limited
    assert matrix(out.pose)[0, 3] == pytest.approx(0.9 - LIMITS.max_translation_per_step)
    assert filt.num_commands == 2 and filt.num_modified == 2


def test_non_finite_target_is_a_violation():
    nan = SE3.unchecked(torch.eye(3, dtype=torch.float64), torch.tensor([float("nan"), 0.0, 0.0], dtype=torch.float64))
    with pytest.raises(SafetyViolation, match="non-finite target"):
        SafetyFilter(LIMITS).filter(ArmCommand(nan, 0.0), state(SE3.identity(dtype=torch.float64)))
    with pytest.raises(SafetyViolation, match="non-finite target"):
        SafetyFilter(LIMITS).filter(ArmCommand(SE3.identity(dtype=torch.float64), float("inf")),
                                    state(SE3.identity(dtype=torch.float64)))
    with pytest.raises(TypeError, match="command must be an ArmCommand"):
        SafetyFilter(LIMITS).filter({"target_pos": [0, 0, 0]}, state(SE3.identity(dtype=torch.float64)))


def frame(ts: float) -> CameraFrame:
    return CameraFrame(rgb=np.zeros((4, 4, 3), np.uint8), timestamp=ts, intrinsics=np.eye(3), extrinsics=np.eye(4),
                       model="pinhole")


def test_stale_and_unsynchronised_frames_are_violations():
    filt = SafetyFilter(LIMITS)
    filt.check_frames({"a": frame(10.0), "b": frame(10.02)}, now=10.1)  # fresh and in sync
    with pytest.raises(SafetyViolation, match=r"stale frame from camera 'b': 0.400 s old, the limit is 0.300 s"):
        filt.check_frames({"a": frame(10.35), "b": frame(10.0)}, now=10.4)
    with pytest.raises(SafetyViolation, match="out of sync"):
        filt.check_frames({"a": frame(10.0), "b": frame(10.2)}, now=10.25)
    with pytest.raises(SafetyViolation, match="stale frame from camera 'a'"):
        filt.check_frames({"a": frame(float("nan"))}, now=10.0)
    with pytest.raises(SafetyViolation, match="no camera frames"):
        filt.check_frames({}, now=0.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(workspace_min=(0, 0, 0), workspace_max=(1, 1, 0)), "workspace_min must be below workspace_max"),
        (dict(workspace_min=(0, 0)), r"workspace_min must be 3 finite numbers"),
        (dict(workspace_max=(1, 1, float("inf"))), r"workspace_max must be 3 finite numbers"),
        (dict(max_translation_per_step=0.0), "max_translation_per_step must be a positive"),
        (dict(max_rotation_per_step=4.0), "max_rotation_per_step must be at most pi"),
        (dict(stale_frame_timeout_s=-1), "stale_frame_timeout_s must be a positive"),
        (dict(sync_tolerance_s="0.1"), "sync_tolerance_s must be a number"),
    ],
)
def test_limit_validation(kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        SafetyLimits(**kwargs)


@pytest.mark.parametrize(
    "action, message",
    [
        ({"target_pos": [0, 0, 0], "gripper": [0]}, "must have the key 'target_quat_wxyz'"),
        ({"target_pos": [0, 0], "target_quat_wxyz": [1, 0, 0, 0], "gripper": [0]}, r"target_pos \(3,\)"),
        ({"target_pos": [0, 0, 0], "target_quat_wxyz": [3, 0, 0, 0], "gripper": [0]}, "close to unit norm"),
        ({"target_pos": [0, 0, np.inf], "target_quat_wxyz": [1, 0, 0, 0], "gripper": [0]}, "must be finite"),
    ],
)
def test_actions_are_validated(action, message):
    with pytest.raises(ValueError, match=message):
        ArmCommand.from_action(action)


def test_action_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q *= np.sign(q[0])
    a = {"target_pos": rng.normal(size=3), "target_quat_wxyz": q, "gripper": np.array([0.25])}
    back = ArmCommand.from_action(a).to_action()
    for k in a:
        np.testing.assert_allclose(back[k], a[k], atol=1e-12)
