"""Builds the arm, cameras, safety filter and teleop device described by a ``robot.yaml``.

:class:`Hardware` connects everything on ``with`` entry (the arm first: a wrist camera's extrinsics need it) and
closes everything on exit, the arm last after ``stop()``, also when an exception leaves the block.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np
import torch

from geotok.groups import SE3

from .calibration import Calibration
from .config import RobotConfig
from .protocols import Arm, Camera, FixedExtrinsics, HandEyeExtrinsics, TeleopCommand
from .safety import SafetyFilter

__all__ = ["Hardware", "build_hardware", "build_safety", "build_teleop", "home_pose", "move_home"]

log = logging.getLogger(__name__)


@dataclass
class Hardware:
    """The connected pieces of a setup.

    Attributes:
        arm: the arm.
        cameras: camera name -> camera.
        calibration: the calibration in use (``None`` in simulation).
        sim: the :class:`~raven.real.sim_backend.SimRobot` for ``backend: sim``.
    """

    arm: Arm
    cameras: dict[str, Camera]
    calibration: Calibration | None = None
    sim: Any = None
    _connected: list[Any] = field(default_factory=list)

    def connect(self) -> None:
        try:
            for part in [self.arm, *self.cameras.values()]:
                part.connect()
                self._connected.append(part)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close cameras, then stop and close the arm; every part is closed even if one fails."""
        errors = []
        for part in reversed(self._connected):
            try:
                if part is self.arm:
                    part.stop()
                part.close()
            except Exception as exc:
                errors.append(exc)
                log.error("closing %s failed: %s", getattr(part, "name", part), exc)
        self._connected.clear()
        if errors:
            raise errors[0]

    def __enter__(self) -> Hardware:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def build_safety(config: RobotConfig) -> SafetyFilter:
    """The safety filter with the configured limits."""
    return SafetyFilter(config.safety)


def home_pose(config: RobotConfig) -> SE3 | None:
    """The configured home pose (``robot.home``) as a world-frame :class:`SE3`, or ``None``."""
    h = config.robot.home
    if h is None:
        return None
    q = np.asarray(h[3:], dtype=np.float64)
    return SE3.from_pos_quat_wxyz(torch.tensor(h[:3], dtype=torch.float64), torch.from_numpy(q / np.linalg.norm(q)))


def move_home(arm: Any, config: RobotConfig, safety: SafetyFilter) -> bool:
    """Move ``arm`` to ``robot.home`` (``moveL``) after :meth:`SafetyFilter.check_home`; ``False`` if there is none.

    Raises:
        SafetyViolation: the home pose is not finite or lies outside the workspace box.
    """
    home = home_pose(config)
    if home is None or not hasattr(arm, "move_to"):
        return False
    safety.check_home(home, "robot.home")
    arm.move_to(home)
    return True


def _build_sim(config: RobotConfig) -> Hardware:
    from .sim_backend import SimRobot

    s = config.sim
    robot = SimRobot(s.task, s.robot, s.cameras, height=s.height, width=s.width, seed=s.seed,
                     control_freq=max(1, int(round(config.rate_hz))))
    robot.connect()
    arm = robot.arm(config.robot.name)
    cameras = {name: robot.camera(name) for name in robot.camera_names}
    return Hardware(arm=arm, cameras=cameras, sim=robot)


def _build_real(config: RobotConfig) -> Hardware:
    from .realsense import RealSenseCamera
    from .robotiq import RobotiqGripper
    from .ur5 import UR5Arm
    from .uvc import UVCCamera

    cal_path = config.calibration_path
    assert cal_path is not None  # checked by the config
    calibration = Calibration.load(cal_path)
    r, g = config.robot, config.gripper
    gripper = None
    if g.type == "robotiq":
        gripper = RobotiqGripper(g.host or r.host, g.port, speed=g.speed, force=g.force,
                                 open_position=g.open_position, closed_position=g.closed_position)
    arm = UR5Arm(r.host, name=r.name, base_to_world=calibration.robot_base(r.name), gripper=gripper,
                 command_period=1.0 / config.rate_hz, stream_hz=r.stream_hz, lookahead_time=r.lookahead_time,
                 gain=r.gain, speed=r.speed, acceleration=r.acceleration)
    missing = [n for n in config.cameras if n not in calibration.cameras]
    if missing:
        raise ValueError(
            f"cameras {missing} of {config.path} are not in the calibration {cal_path} (it has "
            f"{sorted(calibration.cameras)})"
        )
    cameras: dict[str, Camera] = {}
    for name, cc in config.cameras.items():
        cal = calibration.camera(name)
        if cal.mount == "fixed":
            extrinsics: Any = FixedExtrinsics(cal.extrinsics)
        else:
            if cal.robot != arm.name:
                raise ValueError(f"camera {name!r} rides on robot {cal.robot!r}, but the arm is {arm.name!r}")
            extrinsics = HandEyeExtrinsics(lambda: arm.base_to_world @ arm.tcp_in_base(), cal.hand_eye)
        if cc.type == "realsense":
            cameras[name] = RealSenseCamera(name, cal, extrinsics, serial=cc.serial, fps=int(cc.fps),
                                            intrinsics=cc.intrinsics)
        else:
            cameras[name] = UVCCamera(name, cal, extrinsics, device=cc.device, fps=cc.fps, fourcc=cc.fourcc)
    return Hardware(arm=arm, cameras=cameras, calibration=calibration)


def build_hardware(config: RobotConfig) -> Hardware:
    """The (not yet connected, except the simulation) :class:`Hardware` of a config; use it with ``with``."""
    if not isinstance(config, RobotConfig):
        raise TypeError(f"config must be a RobotConfig (load_config), got {type(config).__name__}")
    return _build_sim(config) if config.backend == "sim" else _build_real(config)


def build_teleop(config: RobotConfig, episodes: int = 1) -> Any:
    """The configured teleoperation device (not yet connected); ``episodes`` sizes the ``random`` script."""
    from .teleop import KeyboardTeleop, ScriptedTeleop, SpaceMouseTeleop

    t = config.teleop
    if t.type == "keyboard":
        return KeyboardTeleop(translation_step=t.translation_step, rotation_step=t.rotation_step)
    if t.type == "spacemouse":
        return SpaceMouseTeleop(translation_scale=t.translation_step, rotation_scale=t.rotation_step,
                                deadzone=t.deadzone)
    # "random": a smoke test of the recording path: start, small random motions, stop
    rng = np.random.default_rng(t.seed)
    commands = []
    for _ in range(episodes):
        commands.append(TeleopCommand(events=frozenset({"start"})))
        for i in range(t.steps):
            commands.append(TeleopCommand(delta_pos=rng.uniform(-1, 1, 3) * t.translation_step,
                                          delta_rotvec=rng.uniform(-1, 1, 3) * t.rotation_step,
                                          gripper=1.0 if i >= t.steps // 2 else -1.0,
                                          events=frozenset({"stop"}) if i == t.steps - 1 else frozenset()))
    return ScriptedTeleop(commands, final=("quit",))

