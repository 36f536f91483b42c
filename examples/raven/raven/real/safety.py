"""Safety filter between the policy (or the teleoperator) and the arm.

Every target goes through :meth:`SafetyFilter.filter` before it reaches the arm:

1. a non-finite target raises :class:`SafetyViolation`;
2. the target position is clamped into the workspace box (world frame);
3. the step from the arm's *current* TCP pose is limited: the translation to ``max_translation_per_step`` metres,
   the rotation to ``max_rotation_per_step`` radians (the rotation is slerped, the translation scaled along the
   same direction, so a clamped target still points where the policy wanted to go);
4. the gripper command is clamped to ``[-1, 1]``.

Clamping into the box first and limiting the step second keeps both guarantees when the arm starts inside the box
(a step between two points of a convex box stays inside it); an arm that starts outside moves back towards it in
limited steps.

:meth:`SafetyFilter.check_frames` rejects frames older than ``stale_frame_timeout_s``, frames stamped more than
``sync_tolerance_s`` in the future (a clock mix-up: such a frame would otherwise never become stale) and frame sets
whose timestamps spread more than ``sync_tolerance_s``; :meth:`SafetyFilter.check_arm_states` applies the same age
rules to the arms' states: the control loop stops the arm on any of them. :meth:`SafetyFilter.check_home` refuses a
home pose (a long ``moveL``, not a servo step) that is not finite or lies outside the workspace box.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from geotok.groups import SE3

from .protocols import ArmCommand, ArmState, CameraFrame

__all__ = ["SafetyFilter", "SafetyLimits", "SafetyReport", "SafetyViolation"]


class SafetyViolation(RuntimeError):
    """A condition under which the arm must stop (stale or unsynchronised frames, invalid target, ...)."""


def _vec3(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z), got {value!r}")
    return arr


def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class SafetyLimits:
    """Limits enforced on every command.

    Attributes:
        workspace_min: float ``(3,)`` lower corner of the allowed TCP box, world frame, metres.
        workspace_max: float ``(3,)`` upper corner.
        max_translation_per_step: largest TCP translation per command, metres.
        max_rotation_per_step: largest TCP rotation per command, radians.
        stale_frame_timeout_s: the oldest a camera frame may be when it is used, seconds.
        sync_tolerance_s: the largest spread of the timestamps of one set of frames, seconds.
    """

    workspace_min: Sequence[float] = (-1.0, -1.0, 0.0)
    workspace_max: Sequence[float] = (1.0, 1.0, 1.0)
    max_translation_per_step: float = 0.05
    max_rotation_per_step: float = 0.3
    stale_frame_timeout_s: float = 0.5
    sync_tolerance_s: float = 0.1

    def __post_init__(self) -> None:
        lo = _vec3(self.workspace_min, "workspace_min")
        hi = _vec3(self.workspace_max, "workspace_max")
        if not np.all(lo < hi):
            raise ValueError(
                f"workspace_min must be below workspace_max on every axis, got {lo.tolist()} and {hi.tolist()}"
            )
        object.__setattr__(self, "workspace_min", tuple(lo.tolist()))
        object.__setattr__(self, "workspace_max", tuple(hi.tolist()))
        for name in ("max_translation_per_step", "max_rotation_per_step", "stale_frame_timeout_s", "sync_tolerance_s"):
            object.__setattr__(self, name, _positive(getattr(self, name), name))
        if self.max_rotation_per_step > math.pi:
            raise ValueError(f"max_rotation_per_step must be at most pi, got {self.max_rotation_per_step}")


@dataclass
class SafetyReport:
    """What the filter changed in one command (for logging)."""

    clamped_to_box: bool = False
    translation_limited: bool = False
    rotation_limited: bool = False
    gripper_clamped: bool = False
    requested_translation: float = 0.0
    requested_rotation: float = 0.0

    @property
    def modified(self) -> bool:
        return self.clamped_to_box or self.translation_limited or self.rotation_limited or self.gripper_clamped


def _rotation_angle(r: np.ndarray) -> float:
    c = (float(np.trace(r)) - 1.0) / 2.0
    s = np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    return math.atan2(s, c)


@dataclass
class SafetyFilter:
    """Applies :class:`SafetyLimits` to commands and frames; counts what it changed."""

    limits: SafetyLimits = field(default_factory=SafetyLimits)
    num_commands: int = 0
    num_modified: int = 0

    def filter(self, command: ArmCommand, current: ArmState) -> tuple[ArmCommand, SafetyReport]:
        """The safe version of ``command`` given the arm's ``current`` state.

        Raises:
            SafetyViolation: the target is not finite.
        """
        if not isinstance(command, ArmCommand):
            raise TypeError(f"command must be an ArmCommand, got {type(command).__name__}")
        if not isinstance(current, ArmState):
            raise TypeError(f"current must be an ArmState, got {type(current).__name__}")
        lim = self.limits
        report = SafetyReport()
        target = command.pose.as_matrix().detach().double().cpu().numpy()
        now = current.pose.as_matrix().detach().double().cpu().numpy()
        if not np.all(np.isfinite(target)) or not math.isfinite(command.gripper):
            raise SafetyViolation(f"non-finite target: pose {target.tolist()}, gripper {command.gripper}")

        # 1. the workspace box
        lo, hi = np.asarray(lim.workspace_min), np.asarray(lim.workspace_max)
        pos = np.clip(target[:3, 3], lo, hi)
        report.clamped_to_box = bool(np.any(pos != target[:3, 3]))

        # 2. translation per step
        step = pos - now[:3, 3]
        dist = float(np.linalg.norm(step))
        report.requested_translation = dist
        if dist > lim.max_translation_per_step:
            pos = now[:3, 3] + step * (lim.max_translation_per_step / dist)
            report.translation_limited = True

        # 3. rotation per step (slerp from the current orientation)
        rel = now[:3, :3].T @ target[:3, :3]
        angle = _rotation_angle(rel)
        report.requested_rotation = angle
        if angle > lim.max_rotation_per_step:
            frac = lim.max_rotation_per_step / angle
            rot = now[:3, :3] @ Rotation.from_rotvec(Rotation.from_matrix(rel).as_rotvec() * frac).as_matrix()
            report.rotation_limited = True
        else:
            rot = target[:3, :3]

        # 4. gripper
        grip = float(np.clip(command.gripper, -1.0, 1.0))
        report.gripper_clamped = grip != command.gripper

        self.num_commands += 1
        self.num_modified += int(report.modified)
        safe = SE3(torch.from_numpy(np.ascontiguousarray(rot)), torch.from_numpy(pos.copy()))
        return ArmCommand(pose=safe, gripper=grip), report

    def check_frames(self, frames: Mapping[str, CameraFrame], now: float) -> None:
        """Raise :class:`SafetyViolation` when a frame is stale or the frames are out of sync.

        Args:
            frames: one frame per camera name.
            now: the current host monotonic time, seconds.
        """
        if not frames:
            raise SafetyViolation("no camera frames")
        stamps = {name: float(f.timestamp) for name, f in frames.items()}
        for name, ts in stamps.items():
            self._check_age(f"frame from camera {name!r}", now - ts, "camera stalled or disconnected?")
        spread = max(stamps.values()) - min(stamps.values())
        if spread > self.limits.sync_tolerance_s:
            raise SafetyViolation(
                f"camera frames out of sync: timestamps {stamps} spread {spread:.3f} s, the tolerance is "
                f"{self.limits.sync_tolerance_s:.3f} s"
            )

    def _check_age(self, what: str, age: float, hint: str) -> None:
        lim = self.limits
        if not math.isfinite(age):
            raise SafetyViolation(f"stale {what}: no valid timestamp (age {age}): {hint}")
        if age > lim.stale_frame_timeout_s:
            raise SafetyViolation(f"stale {what}: {age:.3f} s old, the limit is {lim.stale_frame_timeout_s:.3f} s ({hint})")
        if age < -lim.sync_tolerance_s:
            raise SafetyViolation(
                f"{what} is stamped {-age:.3f} s in the future (more than sync_tolerance_s = {lim.sync_tolerance_s:.3f} s): "
                "its clock is not the control loop's monotonic clock"
            )

    def check_arm_states(self, states: Mapping[str, ArmState], now: float) -> None:
        """Raise :class:`SafetyViolation` when an arm's state is stale, from the future or has no timestamp.

        Args:
            states: one :class:`ArmState` per arm name.
            now: the current host monotonic time, seconds.
        """
        for name, state in states.items():
            self._check_age(f"state of arm {name!r}", now - float(state.timestamp), "arm connection stalled?")

    def check_home(self, pose: SE3, name: str = "robot.home") -> None:
        """Raise :class:`SafetyViolation` unless the home ``pose`` (TCP-to-world) is finite and inside the box."""
        m = pose.as_matrix().detach().double().cpu().numpy()
        if not np.all(np.isfinite(m)):
            raise SafetyViolation(f"{name}: expected a finite pose, got {m.tolist()}")
        lo, hi = np.asarray(self.limits.workspace_min), np.asarray(self.limits.workspace_max)
        p = m[:3, 3]
        if np.any(p < lo) or np.any(p > hi):
            raise SafetyViolation(
                f"{name}: position {p.round(4).tolist()} is outside the workspace box {list(lo)} .. {list(hi)}: "
                "move the home pose inside safety.workspace_min/max"
            )
