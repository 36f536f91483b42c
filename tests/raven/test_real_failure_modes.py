"""Real-arm failure modes (issue 18, case 7): the home pose is checked against the workspace box, frames and arm
states stamped in the future or stale stop the loop, and a gripper-size mismatch is refused before the run."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from example_scripts import load_script
from hypothesis import given, settings

from geotok.groups import SE3
from geotok.testing import strategies as gst
from raven.real.config import ConfigError, RobotConfig
from raven.real.control_loop import ControlLoop
from raven.real.factory import move_home
from raven.real.protocols import ArmState, CameraFrame
from raven.real.safety import SafetyFilter, SafetyLimits, SafetyViolation

LIMITS = SafetyLimits(workspace_min=(0.2, -0.4, 0.0), workspace_max=(0.8, 0.4, 0.5))


def _frame(ts: float) -> CameraFrame:
    return CameraFrame(np.zeros((4, 4, 3), np.uint8), ts, np.eye(3), np.eye(4), "pinhole")


def _state(ts: float, gripper_dims: int = 1) -> ArmState:
    return ArmState(SE3.from_matrix(torch.eye(4, dtype=torch.float64)), np.zeros(gripper_dims), ts)


def test_a_home_outside_the_workspace_box_is_a_config_error():
    base = {"backend": "sim", "safety": {"workspace_min": [0.2, -0.4, 0.0], "workspace_max": [0.8, 0.4, 0.5]}}
    RobotConfig.from_dict({**base, "robot": {"home": [0.5, 0.0, 0.3, 1, 0, 0, 0]}})
    with pytest.raises(ConfigError, match=r"robot.home: position \[0.5, 0.0, 0.9\] is outside the workspace box"):
        RobotConfig.from_dict({**base, "robot": {"home": [0.5, 0.0, 0.9, 1, 0, 0, 0]}})
    with pytest.raises(ConfigError, match="robot.home: the quaternion"):
        RobotConfig.from_dict({**base, "robot": {"home": [0.5, 0.0, 0.3, 0, 0, 0, 0]}})
    with pytest.raises(ConfigError, match="robot.home: expected finite numbers"):
        RobotConfig.from_dict({**base, "robot": {"home": [0.5, float("nan"), 0.3, 1, 0, 0, 0]}})


@settings(max_examples=30)
@given(pose=gst.se3_elements(max_translation=1.0))
def test_check_home_accepts_exactly_the_poses_inside_the_box(pose):
    p = pose.translation.numpy()
    inside = bool(np.all(p >= LIMITS.workspace_min) and np.all(p <= LIMITS.workspace_max))
    safety = SafetyFilter(LIMITS)
    if inside:
        safety.check_home(pose)
    else:
        with pytest.raises(SafetyViolation, match="outside the workspace box"):
            safety.check_home(pose)


def test_move_home_checks_before_moving():
    class Arm:
        moved: list = []

        def move_to(self, pose):
            self.moved.append(pose)

    def config(home):
        return SimpleNamespace(robot=SimpleNamespace(home=home))

    arm = Arm()
    with pytest.raises(SafetyViolation, match="robot.home"):
        move_home(arm, config([0.5, 0.0, 2.0, 1, 0, 0, 0]), SafetyFilter(LIMITS))
    assert arm.moved == []
    assert move_home(arm, config([0.5, 0.0, 0.3, 1, 0, 0, 0]), SafetyFilter(LIMITS)) and len(arm.moved) == 1
    assert not move_home(arm, config(None), SafetyFilter(LIMITS))


def test_frames_and_arm_states_from_the_future_stale_or_unstamped_are_violations():
    safety = SafetyFilter(LIMITS)
    now = 100.0
    safety.check_frames({"a": _frame(now - 0.01)}, now)
    safety.check_arm_states({"robot0": _state(now - 0.01)}, now)
    with pytest.raises(SafetyViolation, match="camera 'a'.* in the future"):
        safety.check_frames({"a": _frame(now + 5.0)}, now)
    with pytest.raises(SafetyViolation, match="state of arm 'robot0'.* in the future"):
        safety.check_arm_states({"robot0": _state(now + 5.0)}, now)
    with pytest.raises(SafetyViolation, match="stale state of arm 'robot0'"):
        safety.check_arm_states({"robot0": _state(now - 2.0)}, now)
    with pytest.raises(SafetyViolation, match="no valid timestamp"):
        safety.check_arm_states({"robot0": _state(float("nan"))}, now)


def test_the_control_loop_stops_on_a_stale_arm_state():
    class StaleArm:
        name = "robot0"

        def __init__(self):
            self.stopped = 0

        def read_state(self):
            return _state(time.monotonic() - 10.0)

        def command(self, command):
            raise AssertionError("a stale arm must not be commanded")

        def stop(self):
            self.stopped += 1

        def connect(self): pass
        def close(self): pass
        def __enter__(self): return self
        def __exit__(self, *a): pass

    class Camera:
        name = "agentview"

        def grab(self):
            return _frame(time.monotonic())

        def connect(self): pass
        def close(self): pass
        def __enter__(self): return self
        def __exit__(self, *a): pass

    class Policy:
        horizon, n_action_steps = 16, 8

        def reset(self):
            pass

        def select_action(self, obs):
            raise AssertionError("the policy must not run on a stale state")

    arm = StaleArm()
    result = ControlLoop(arm, {"agentview": Camera()}, Policy(), SafetyFilter(LIMITS), max_steps=2).run()
    assert result.reason == "safety" and "stale state of arm 'robot0'" in str(result.error)
    assert arm.stopped >= 1


def test_check_policy_matches_refuses_a_gripper_size_mismatch():
    deploy = load_script("deploy")

    class Camera:
        def grab(self):
            return _frame(time.monotonic())

    def hardware(gripper_dims):
        arm = SimpleNamespace(name="robot0", read_state=lambda: _state(time.monotonic(), gripper_dims))
        return SimpleNamespace(arm=arm, cameras={"agentview": Camera()})

    model = SimpleNamespace(cameras=("agentview",), camera_models=("pinhole",), robots=("robot0",), gripper_dims=(2,))
    policy = SimpleNamespace(config=SimpleNamespace(model=model))
    deploy.check_policy_matches(policy, hardware(2))
    with pytest.raises(SystemExit, match=r"2-number gripper state .* reports 1"):
        deploy.check_policy_matches(policy, hardware(1))
