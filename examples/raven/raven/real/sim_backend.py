"""The hardware protocols over a robosuite simulation (:class:`raven.sim.env.RavenSimEnv`, a UR5e by default).

The deployment loop and the recorder run unchanged on it, so the whole real-robot path (frames with camera
parameters, the safety filter, the policy, the dataset writer, Ctrl-C handling) is exercised without hardware.

One :class:`SimRobot` owns the environment; :class:`SimArm` and :class:`SimCamera` are views of it. A command steps
the simulation once (the environment runs at the loop's rate: ``control_freq = rate_hz``), and the cameras then
show the new state, and a wrist camera's extrinsics follow the arm. The simulated world does not move between
steps, so a frame is as fresh as the moment it is grabbed and carries that host time; :meth:`SimCamera.stall`
freezes a camera (its image and timestamp stop changing) to exercise the stale-frame stop.
:meth:`SimArm.stop` stops stepping: nothing is commanded after it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from geotok.groups import SE3

from .protocols import ArmCommand, ArmState, CameraFrame, _ContextManager

__all__ = ["SimArm", "SimCamera", "SimRobot"]


class SimRobot:
    """A :class:`~raven.sim.env.RavenSimEnv` shared by a :class:`SimArm` and its :class:`SimCamera` s.

    Args:
        task: robosuite task ("Lift", "Stack", ...).
        robot: robosuite robot ("UR5e").
        cameras: camera names (``None``: the task's defaults).
        height: image height.
        width: image width.
        seed: seed of the reset.
        control_freq: simulation control steps per second (match the control loop's rate).
        env: an existing environment to use instead (its settings win).
        env_kwargs: more keyword arguments for :class:`~raven.sim.env.RavenSimEnv`.
    """

    def __init__(
        self,
        task: str = "Lift",
        robot: str = "UR5e",
        cameras: Sequence[str] | None = None,
        *,
        height: int = 84,
        width: int = 84,
        seed: int | None = 0,
        control_freq: int = 5,
        env: Any = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        self.task, self.robot = task, robot
        self.camera_names = None if cameras is None else list(cameras)
        self.height, self.width, self.seed, self.control_freq = height, width, seed, int(control_freq)
        self.env_kwargs = dict(env_kwargs or {})
        self.env = env
        self._own_env = env is None
        self.obs: dict[str, Any] | None = None
        self.stamp = float("nan")
        self.steps = 0
        self.success = False

    def connect(self) -> None:
        """Make the environment (if needed) and reset it."""
        if self.obs is not None:
            return
        if self.env is None:
            from raven.sim.env import RavenSimEnv

            self.env = RavenSimEnv(self.task, self.robot, self.camera_names, self.height, self.width, self.seed,
                                   control_freq=self.control_freq, **self.env_kwargs)
        self.camera_names = list(self.env.camera_names)
        self._set(self.env.reset(self.seed))

    def _set(self, obs: dict[str, Any]) -> None:
        self.obs, self.stamp = obs, time.monotonic()

    def step(self, action: dict[str, dict[str, Any]]) -> None:
        if self.obs is None:
            raise RuntimeError("the simulation is not connected: call connect() first")
        obs, _, _, info = self.env.step(action)
        self.steps += 1
        self.success = self.success or bool(info.get("success", False))
        self._set(obs)

    def close(self) -> None:
        if self.env is not None and self._own_env:
            self.env.close()
            self.env = None
        self.obs = None

    def arm(self, name: str = "robot0") -> SimArm:
        return SimArm(self, name)

    def camera(self, name: str) -> SimCamera:
        return SimCamera(self, name)


class SimArm(_ContextManager):
    """An arm of a :class:`SimRobot` as a :class:`~raven.real.protocols.Arm`.

    Attributes:
        commands: every command received (for tests and logs).
        stopped: :meth:`stop` was called and no command came after it.
    """

    def __init__(self, robot: SimRobot, name: str = "robot0") -> None:
        self.robot, self.name = robot, name
        self.commands: list[ArmCommand] = []
        self.stopped = False
        self.stop_calls = 0

    def connect(self) -> None:
        self.robot.connect()
        if self.name not in self.robot.obs["robots"]:  # type: ignore[index]
            raise ValueError(f"the simulation has no robot {self.name!r}; it has {sorted(self.robot.obs['robots'])}")

    def close(self) -> None:
        self.stop()
        self.robot.close()

    def read_state(self) -> ArmState:
        if self.robot.obs is None:
            raise RuntimeError(f"arm {self.name!r} is not connected: call connect() first")
        r = self.robot.obs["robots"][self.name]
        pose = SE3.from_pos_quat_wxyz(torch.as_tensor(np.asarray(r["eef_pos"], np.float64)),
                                      torch.as_tensor(np.asarray(r["eef_quat_wxyz"], np.float64)))
        # a paused simulation does not move between steps: its state is current when it is read
        return ArmState(pose=pose, gripper=np.asarray(r["gripper"], np.float64).copy(), timestamp=time.monotonic())

    def command(self, command: ArmCommand) -> None:
        if not isinstance(command, ArmCommand):
            raise TypeError(f"command must be an ArmCommand, got {type(command).__name__}")
        self.stopped = False
        self.commands.append(command)
        self.robot.step({self.name: command.to_action()})

    def stop(self) -> None:
        self.stopped = True
        self.stop_calls += 1


class SimCamera(_ContextManager):
    """A camera of a :class:`SimRobot` as a :class:`~raven.real.protocols.Camera` (exact simulated parameters)."""

    def __init__(self, robot: SimRobot, name: str) -> None:
        self.robot, self.name = robot, name
        self._frozen: CameraFrame | None = None

    def stall(self, stalled: bool = True) -> None:
        """Freeze (or unfreeze) this camera: :meth:`grab` keeps returning the last frame with its old timestamp."""
        self._frozen = self.grab() if stalled else None

    def connect(self) -> None:
        self.robot.connect()
        if self.name not in self.robot.obs["cameras"]:  # type: ignore[index]
            raise ValueError(f"the simulation has no camera {self.name!r}; it has {sorted(self.robot.obs['cameras'])}")

    def close(self) -> None:
        pass  # the robot owns the environment

    def grab(self) -> CameraFrame:
        if self._frozen is not None:
            return self._frozen
        if self.robot.obs is None:
            raise RuntimeError(f"camera {self.name!r} is not connected: call connect() first")
        c = self.robot.obs["cameras"][self.name]
        if "rgb" not in c:
            raise RuntimeError(f"camera {self.name!r}: the simulation renders no images (render=False)")
        return CameraFrame(rgb=np.asarray(c["rgb"]), timestamp=time.monotonic(), intrinsics=np.asarray(c["intrinsics"]),
                           extrinsics=np.asarray(c["extrinsics"]), model=c.get("model", "pinhole"),
                           distortion=c.get("distortion"), index=self.robot.steps)
