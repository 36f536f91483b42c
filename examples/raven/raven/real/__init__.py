"""RAVEN on a real arm: hardware protocols and backends, calibration, safety, deployment and recording.

Read it in this order:

- :mod:`raven.real.protocols`     ``Arm``, ``Camera``, ``Teleop`` and the values they exchange
- :mod:`raven.real.calibration`   the calibration file: every camera and arm base in one world frame
- :mod:`raven.real.calibrate`     the OpenCV procedures that produce it (intrinsics, hand-eye) and undistortion
- :mod:`raven.real.safety`        workspace box, per-step limits, stale/unsynchronised frames
- :mod:`raven.real.control_loop`  the fixed-rate deployment loop (frames -> policy -> safety -> arm)
- :mod:`raven.real.recorder`      teleoperated demonstrations -> the RAVEN dataset format
- :mod:`raven.real.teleop`        keyboard, SpaceMouse, leader-arm and scripted teleoperation
- :mod:`raven.real.config`        the ``robot.yaml`` schema; :mod:`raven.real.factory` builds backends from it
- backends: :mod:`raven.real.ur5` (``ur-rtde``), :mod:`raven.real.robotiq` (URCap socket),
  :mod:`raven.real.realsense` (``pyrealsense2``), :mod:`raven.real.uvc` (OpenCV ``VideoCapture``),
  :mod:`raven.real.sim_backend` (robosuite, for tests without hardware)

The hardware libraries (``ur-rtde``, ``pyrealsense2``, ``pyspacemouse``) are imported only when a backend connects,
so this package imports and its tests run without them.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "Arm": "protocols",
    "ArmCommand": "protocols",
    "ArmState": "protocols",
    "Camera": "protocols",
    "CameraFrame": "protocols",
    "FixedExtrinsics": "protocols",
    "HandEyeExtrinsics": "protocols",
    "Teleop": "protocols",
    "TeleopCommand": "protocols",
    "Calibration": "calibration",
    "CalibrationError": "calibration",
    "CameraCalibration": "calibration",
    "SafetyFilter": "safety",
    "SafetyLimits": "safety",
    "SafetyViolation": "safety",
    "ControlLoop": "control_loop",
    "LoopResult": "control_loop",
    "DemoRecorder": "recorder",
    "RobotConfig": "config",
    "load_config": "config",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
