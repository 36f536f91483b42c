"""The ``robot.yaml`` schema: backends, hosts, cameras, calibration file, rates, safety limits, teleop, recording.

Example (``examples/raven/configs/ur5_real.yaml``)::

    backend: real                  # real | sim
    rate_hz: 5                     # control loop and recording rate
    n_action_steps: 8              # of the 16 predicted steps, executed before predicting again
    device: cpu                    # torch device of the policy
    calibration: calibration.yaml  # relative to this file
    robot: {name: robot0, type: ur5, host: 192.168.1.10, stream_hz: 125, lookahead_time: 0.1, gain: 300}
    gripper: {type: robotiq, port: 63352, speed: 255, force: 150}
    cameras:
      agentview: {type: realsense, serial: "123456789012", fps: 30}
      robot0_eye_in_hand: {type: uvc, device: /dev/video0, fps: 30, fourcc: MJPG}
    safety: {workspace_min: [0.2, -0.4, 0.0], workspace_max: [0.8, 0.4, 0.5], max_translation_per_step: 0.03,
             max_rotation_per_step: 0.2, stale_frame_timeout_s: 0.5, sync_tolerance_s: 0.1}
    teleop: {type: keyboard, translation_step: 0.01, rotation_step: 0.05}
    recording: {dataset: data/real/pick, task: pick, max_episode_steps: 600}
    inference: {mode: async, blending: crossfade, margin_s: 0.05}   # default: {mode: sync}

``backend: sim`` replaces ``robot``/``gripper``/``cameras``/``calibration`` by a ``sim`` section (robosuite task,
robot, cameras, image size, seed). Every key is checked: an unknown key (a typo) or a wrong value fails with the
file and the key's path in the message.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .async_inference import InferenceSettings
from .safety import SafetyLimits

__all__ = [
    "CameraConfig",
    "ConfigError",
    "GripperConfig",
    "RecordingConfig",
    "RobotArmConfig",
    "RobotConfig",
    "SimConfig",
    "TeleopConfig",
    "load_config",
]

BACKENDS = ("real", "sim")
CAMERA_TYPES = ("realsense", "uvc")
TELEOP_TYPES = ("keyboard", "spacemouse", "random")


class ConfigError(ValueError):
    """An invalid ``robot.yaml``; the message names the key."""


def _check_keys(data: Any, allowed: set[str], where: str) -> dict[str, Any]:
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; allowed keys are {sorted(allowed)}")
    return dict(data)


def _number(value: Any, where: str, *, positive: bool = True, integer: bool = False) -> Any:
    ok_types = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, ok_types) or not math.isfinite(value):
        raise ConfigError(f"{where}: expected {'an integer' if integer else 'a number'}, got {value!r}")
    if positive and not value > 0:
        raise ConfigError(f"{where}: expected a positive value, got {value!r}")
    return value


def _string(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a non-empty string, got {value!r}")
    return value


def _choice(value: Any, choices: tuple[str, ...], where: str) -> str:
    if value not in choices:
        raise ConfigError(f"{where}: expected one of {list(choices)}, got {value!r}")
    return value


def _section(cls: type, data: Any, where: str) -> Any:
    names = {f.name for f in fields(cls)}
    d = _check_keys(data, names, where)
    obj = cls(**d)
    obj.validate(where)
    return obj


@dataclass
class RobotArmConfig:
    """``robot``: the arm (UR5 over RTDE)."""

    name: str = "robot0"
    type: str = "ur5"
    host: str = ""
    stream_hz: float | None = 125.0
    lookahead_time: float = 0.1
    gain: float = 300.0
    speed: float = 0.25
    acceleration: float = 0.5
    home: list[float] | None = None  # world TCP pose [x, y, z, qw, qx, qy, qz] moved to (moveL) before a run

    def validate(self, where: str) -> None:
        _string(self.name, f"{where}.name")
        _choice(self.type, ("ur5", "ur5e"), f"{where}.type")
        if self.stream_hz is not None:
            _number(self.stream_hz, f"{where}.stream_hz")
        for key in ("lookahead_time", "gain", "speed", "acceleration"):
            _number(getattr(self, key), f"{where}.{key}")
        if self.home is not None and (
            not isinstance(self.home, list) or len(self.home) != 7 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.home)
        ):
            raise ConfigError(f"{where}.home: expected [x, y, z, qw, qx, qy, qz], got {self.home!r}")


@dataclass
class GripperConfig:
    """``gripper``: a Robotiq gripper behind the URCap socket (host defaults to the robot's)."""

    type: str = "robotiq"
    host: str | None = None
    port: int = 63352
    speed: int = 255
    force: int = 150
    open_position: int = 0
    closed_position: int = 255

    def validate(self, where: str) -> None:
        _choice(self.type, ("robotiq", "none"), f"{where}.type")
        if self.host is not None:
            _string(self.host, f"{where}.host")
        _number(self.port, f"{where}.port", integer=True)
        for key in ("speed", "force", "open_position", "closed_position"):
            v = _number(getattr(self, key), f"{where}.{key}", positive=False, integer=True)
            if not 0 <= v <= 255:
                raise ConfigError(f"{where}.{key}: expected 0..255, got {v}")


@dataclass
class CameraConfig:
    """``cameras.<name>``: a RealSense (``serial``) or a UVC/OpenCV device (``device``)."""

    type: str = "uvc"
    serial: str | None = None
    device: int | str = 0
    fps: float = 30.0
    fourcc: str | None = "MJPG"
    intrinsics: str = "calibration"  # RealSense only: calibration | device

    def validate(self, where: str) -> None:
        _choice(self.type, CAMERA_TYPES, f"{where}.type")
        _number(self.fps, f"{where}.fps")
        if self.serial is not None and not isinstance(self.serial, (str, int)):
            raise ConfigError(f"{where}.serial: expected the serial number as a string, got {self.serial!r}")
        if self.serial is not None:
            self.serial = str(self.serial)
        if isinstance(self.device, bool) or not isinstance(self.device, (int, str)):
            raise ConfigError(f"{where}.device: expected an index or a device path, got {self.device!r}")
        _choice(self.intrinsics, ("calibration", "device"), f"{where}.intrinsics")
        if self.type == "uvc" and self.intrinsics == "device":
            raise ConfigError(f"{where}.intrinsics: a UVC camera has no factory intrinsics; use 'calibration'")


@dataclass
class TeleopConfig:
    """``teleop``: the recording device."""

    type: str = "keyboard"
    translation_step: float = 0.01  # keyboard: metres per key press; spacemouse: metres per step at full deflection
    rotation_step: float = 0.05
    deadzone: float = 0.05
    steps: int = 20  # random: steps per episode
    seed: int = 0  # random

    def validate(self, where: str) -> None:
        _choice(self.type, TELEOP_TYPES, f"{where}.type")
        _number(self.translation_step, f"{where}.translation_step")
        _number(self.rotation_step, f"{where}.rotation_step")
        _number(self.deadzone, f"{where}.deadzone", positive=False)
        _number(self.steps, f"{where}.steps", integer=True)
        _number(self.seed, f"{where}.seed", positive=False, integer=True)


@dataclass
class RecordingConfig:
    """``recording``: where demonstrations go."""

    dataset: str = "data/real/demos"
    task: str = "real_task"
    max_episode_steps: int = 1000
    compression: str | None = "gzip"

    def validate(self, where: str) -> None:
        _string(self.dataset, f"{where}.dataset")
        _string(self.task, f"{where}.task")
        _number(self.max_episode_steps, f"{where}.max_episode_steps", integer=True)
        if self.compression not in ("gzip", "lzf", None):
            raise ConfigError(f"{where}.compression: expected gzip, lzf or null, got {self.compression!r}")


@dataclass
class SimConfig:
    """``sim``: the robosuite stand-in for the hardware (``backend: sim``)."""

    task: str = "Lift"
    robot: str = "UR5e"
    cameras: list[str] | None = None
    height: int = 84
    width: int = 84
    seed: int = 0

    def validate(self, where: str) -> None:
        _string(self.task, f"{where}.task")
        _string(self.robot, f"{where}.robot")
        if self.cameras is not None and (
            not isinstance(self.cameras, list) or not self.cameras or not all(isinstance(c, str) for c in self.cameras)
        ):
            raise ConfigError(f"{where}.cameras: expected a list of camera names, got {self.cameras!r}")
        _number(self.height, f"{where}.height", integer=True)
        _number(self.width, f"{where}.width", integer=True)
        _number(self.seed, f"{where}.seed", positive=False, integer=True)


@dataclass
class RobotConfig:
    """A whole ``robot.yaml`` (see the module docstring)."""

    backend: str = "real"
    rate_hz: float = 5.0
    n_action_steps: int = 8
    device: str = "cpu"
    calibration: str | None = None
    robot: RobotArmConfig = field(default_factory=RobotArmConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    inference: InferenceSettings = field(default_factory=InferenceSettings)
    path: Path | None = None  # the file it was read from (relative paths resolve against its directory)

    def resolve(self, relative: str) -> Path:
        """A path from the file, relative to the file's directory."""
        p = Path(os.path.expanduser(relative))
        if p.is_absolute() or self.path is None:
            return p
        return self.path.parent / p

    @property
    def calibration_path(self) -> Path | None:
        return None if self.calibration is None else self.resolve(self.calibration)

    @classmethod
    def from_dict(cls, data: Any, where: str = "robot.yaml") -> RobotConfig:
        top = {"backend", "rate_hz", "n_action_steps", "device", "calibration", "robot", "gripper", "cameras",
               "safety", "teleop", "recording", "sim", "inference"}
        d = _check_keys(data, top, where)
        cfg = cls()
        cfg.backend = _choice(d.get("backend", "real"), BACKENDS, f"{where}: backend")
        cfg.rate_hz = float(_number(d.get("rate_hz", 5.0), f"{where}: rate_hz"))
        cfg.n_action_steps = _number(d.get("n_action_steps", 8), f"{where}: n_action_steps", integer=True)
        cfg.device = _string(d.get("device", "cpu"), f"{where}: device")
        if d.get("calibration") is not None:
            cfg.calibration = _string(d["calibration"], f"{where}: calibration")
        cfg.robot = _section(RobotArmConfig, d.get("robot"), f"{where}: robot")
        cfg.gripper = _section(GripperConfig, d.get("gripper"), f"{where}: gripper")
        cams = d.get("cameras") or {}
        if not isinstance(cams, Mapping):
            raise ConfigError(f"{where}: cameras: expected a mapping of camera name -> settings, got {cams!r}")
        cfg.cameras = {str(n): _section(CameraConfig, c, f"{where}: cameras.{n}") for n, c in cams.items()}
        safety = _check_keys(d.get("safety"), {f.name for f in fields(SafetyLimits)}, f"{where}: safety")
        try:
            cfg.safety = SafetyLimits(**safety)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: safety: {exc}") from None
        cfg.teleop = _section(TeleopConfig, d.get("teleop"), f"{where}: teleop")
        cfg.recording = _section(RecordingConfig, d.get("recording"), f"{where}: recording")
        cfg.sim = _section(SimConfig, d.get("sim"), f"{where}: sim")
        try:
            cfg.inference = _section(InferenceSettings, d.get("inference"), f"{where}: inference")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if cfg.backend == "real":
            if not cfg.robot.host:
                raise ConfigError(f"{where}: robot.host: the real backend needs the controller's IP address")
            if cfg.calibration is None:
                raise ConfigError(f"{where}: calibration: the real backend needs a calibration file")
            if not cfg.cameras:
                raise ConfigError(f"{where}: cameras: the real backend needs at least one camera")
        safe = cfg.safety
        if cfg.robot.home is not None:
            _check_home(cfg.robot.home, safe, f"{where}: robot.home")
        if safe.stale_frame_timeout_s < 1.0 / cfg.rate_hz:
            raise ConfigError(
                f"{where}: safety.stale_frame_timeout_s ({safe.stale_frame_timeout_s}) must be at least one control "
                f"period (1 / rate_hz = {1.0 / cfg.rate_hz:.3f} s)"
            )
        return cfg


def _check_home(home: list[float], safety: SafetyLimits, where: str) -> None:
    """``robot.home``: finite, a non-zero quaternion, the position inside the safety workspace box."""
    if not all(math.isfinite(v) for v in home):
        raise ConfigError(f"{where}: expected finite numbers, got {home!r}")
    if math.sqrt(sum(v * v for v in home[3:])) < 1e-6:
        raise ConfigError(f"{where}: the quaternion [qw, qx, qy, qz] = {home[3:]!r} has zero norm")
    lo, hi = safety.workspace_min, safety.workspace_max
    if any(not lo[i] <= home[i] <= hi[i] for i in range(3)):
        raise ConfigError(
            f"{where}: position {home[:3]!r} is outside the workspace box {list(lo)} .. {list(hi)} "
            "(safety.workspace_min/max): move the home pose inside the box"
        )


def load_config(path: str | os.PathLike[str]) -> RobotConfig:
    """Read and validate a ``robot.yaml``."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"robot config {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    cfg = RobotConfig.from_dict(data, where=str(path))
    cfg.path = path.resolve()
    return cfg
