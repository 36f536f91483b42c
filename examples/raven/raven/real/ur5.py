"""Universal Robots UR5 / UR5e backend on ``ur-rtde`` (``pip install ur-rtde``), with an optional Robotiq gripper.

``ur-rtde`` is imported when the arm connects, never at import time, so the project installs and tests without it.

Frames: the controller reports and takes TCP poses in the robot's *base* frame as ``(x, y, z, rx, ry, rz)`` with a
rotation vector; this backend converts them to and from the world frame with ``base_to_world`` (from the
calibration file), so everything above it speaks world-frame :class:`~geotok.groups.SE3` poses.

Motion: the policy runs at a few Hz but the UR controller wants servo targets at its own rate. With
``stream_hz`` set (default 125 Hz) a background thread interpolates from the last commanded pose to each new target
over ``command_period`` seconds (slerp + lerp) and streams ``servoL(pose, speed, acceleration, time,
lookahead_time, gain)`` at that rate; with ``stream_hz=None`` every :meth:`UR5Arm.command` is one ``servoL`` with
``time = command_period``. :meth:`UR5Arm.stop` ends the stream and calls ``servoStop``; :meth:`UR5Arm.close` also
stops the RTDE control script (``stopScript``), so nothing is left commanded.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from geotok.groups import SE3

from .protocols import ArmCommand, ArmState, _ContextManager, pose_from_matrix, pose_to_matrix
from .robotiq import RobotiqGripper

__all__ = ["UR5Arm", "import_rtde", "pose_to_rtde", "rtde_to_pose"]

log = logging.getLogger(__name__)


def import_rtde() -> tuple[Any, Any]:
    """``(rtde_control, rtde_receive)`` modules of ``ur-rtde``, with a clear error when it is not installed."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the UR5 backend needs the 'ur-rtde' package (import names rtde_control, rtde_receive): "
            "pip install ur-rtde"
        ) from exc
    return rtde_control, rtde_receive


def rtde_to_pose(values: Any) -> SE3:
    """A UR pose ``(x, y, z, rx, ry, rz)`` (metres, rotation vector in radians) as a float64 :class:`SE3`."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise ValueError(f"a UR pose must be 6 finite numbers (x, y, z, rx, ry, rz), got {values!r}")
    return SE3.from_pos_rotvec(torch.from_numpy(v[:3].copy()), torch.from_numpy(v[3:].copy()))


def pose_to_rtde(pose: SE3) -> list[float]:
    """A float64 :class:`SE3` as the UR pose list ``[x, y, z, rx, ry, rz]``."""
    p, w = pose.double().to_pos_rotvec()
    return [float(x) for x in p.detach().cpu().tolist()] + [float(x) for x in w.detach().cpu().tolist()]


class _Interpolator:
    """Pose along a straight line (lerp + slerp) from ``start`` to ``goal`` over ``duration`` seconds."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, t0: float, duration: float) -> None:
        self.start, self.goal, self.t0, self.duration = start, goal, t0, max(duration, 1e-6)
        self._slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], goal[:3, :3]])))

    def __call__(self, t: float) -> np.ndarray:
        s = min(1.0, max(0.0, (t - self.t0) / self.duration))
        out = np.eye(4)
        out[:3, :3] = self._slerp(s).as_matrix()
        out[:3, 3] = (1 - s) * self.start[:3, 3] + s * self.goal[:3, 3]
        return out


class UR5Arm(_ContextManager):
    """A UR5 over RTDE, commanded by world-frame TCP targets.

    Args:
        host: the controller's IP address.
        name: the robot's name in observations and actions.
        base_to_world: float (4, 4) robot base in the world frame.
        gripper: a :class:`~raven.real.robotiq.RobotiqGripper`, or ``None`` for an arm without one.
        command_period: seconds between two commands of the control loop (``1 / rate``).
        stream_hz: rate of the interpolating servo stream, or ``None`` for one ``servoL`` per command.
        lookahead_time: ``servoL`` look-ahead, seconds in ``[0.03, 0.2]``.
        gain: ``servoL`` proportional gain in ``[100, 2000]``.
        speed: ``servoL``/``moveL`` tool speed, m/s (``servoL`` ignores it in current ur-rtde).
        acceleration: tool acceleration, m/s^2.
        stop_deceleration: deceleration of ``servoStop``, m/s^2.
        gripper_deadband: the smallest change of the normalised gripper command sent to the gripper.
        rtde_modules: ``(rtde_control, rtde_receive)`` to use instead of importing ``ur-rtde`` (tests).
    """

    def __init__(
        self,
        host: str,
        *,
        name: str = "robot0",
        base_to_world: Any = None,
        gripper: RobotiqGripper | None = None,
        command_period: float = 0.2,
        stream_hz: float | None = 125.0,
        lookahead_time: float = 0.1,
        gain: float = 300.0,
        speed: float = 0.25,
        acceleration: float = 0.5,
        stop_deceleration: float = 2.0,
        gripper_deadband: float = 0.02,
        rtde_modules: tuple[Any, Any] | None = None,
    ) -> None:
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be the controller's IP address or host name, got {host!r}")
        if not 0.03 <= lookahead_time <= 0.2:
            raise ValueError(f"lookahead_time must be in [0.03, 0.2] s, got {lookahead_time}")
        if not 100 <= gain <= 2000:
            raise ValueError(f"gain must be in [100, 2000], got {gain}")
        if not command_period > 0:
            raise ValueError(f"command_period must be positive, got {command_period}")
        if stream_hz is not None and not 10 <= stream_hz <= 500:
            raise ValueError(f"stream_hz must be in [10, 500] Hz or None, got {stream_hz}")
        self.host, self.name = host, name
        self.base_to_world = pose_to_matrix(pose_from_matrix(np.eye(4) if base_to_world is None else base_to_world,
                                                             name="base_to_world"))
        self._world_to_base = np.linalg.inv(self.base_to_world)
        self.gripper = gripper
        self.command_period, self.stream_hz = float(command_period), stream_hz
        self.lookahead_time, self.gain = float(lookahead_time), float(gain)
        self.speed, self.acceleration = float(speed), float(acceleration)
        self.stop_deceleration, self.gripper_deadband = float(stop_deceleration), float(gripper_deadband)
        self._modules = rtde_modules
        self.control: Any = None
        self.receive: Any = None
        self._last_gripper: float | None = None
        self._lock = threading.Lock()
        self._interp: _Interpolator | None = None
        self._stream: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self._stream_error: BaseException | None = None

    # ---------------------------------------------------------------------------------- connection

    def connect(self) -> None:
        if self.control is not None:
            return
        control_mod, receive_mod = self._modules or import_rtde()
        try:
            self.receive = receive_mod.RTDEReceiveInterface(self.host)
            self.control = control_mod.RTDEControlInterface(self.host)
        except RuntimeError as exc:
            self.receive = self.control = None
            raise ConnectionError(
                f"cannot connect to the UR controller at {self.host} over RTDE ({exc}); is the robot on, in remote "
                "control mode, and reachable?"
            ) from exc
        if self.gripper is not None:
            try:
                self.gripper.connect()
                self.gripper.activate()
            except BaseException:
                self.close()
                raise

    def close(self) -> None:
        if self.control is None:
            if self.gripper is not None:
                self.gripper.close()
            return
        try:
            self.stop()
        finally:
            try:
                self.control.stopScript()
                self.control.disconnect()
                self.receive.disconnect()
            finally:
                self.control = self.receive = None
                if self.gripper is not None:
                    self.gripper.close()

    def _require(self) -> None:
        if self.control is None:
            raise RuntimeError(f"arm {self.name!r} ({self.host}) is not connected: call connect() first")
        if self._stream_error is not None:
            err, self._stream_error = self._stream_error, None
            raise RuntimeError(f"the servo stream of arm {self.name!r} failed: {err}") from err

    # ---------------------------------------------------------------------------------- state

    def tcp_in_base(self) -> np.ndarray:
        """float64 (4, 4) TCP-to-base as the controller reports it."""
        self._require()
        return pose_to_matrix(rtde_to_pose(self.receive.getActualTCPPose()))

    def read_state(self) -> ArmState:
        tcp = self.tcp_in_base()
        stamp = time.monotonic()
        world = pose_from_matrix(self.base_to_world @ tcp)
        grip = [self.gripper.normalized_position()] if self.gripper is not None else []
        return ArmState(pose=world, gripper=np.asarray(grip, dtype=np.float64), timestamp=stamp)

    # ---------------------------------------------------------------------------------- motion

    def _servo(self, pose_base: np.ndarray, duration: float) -> None:
        self.control.servoL(pose_to_rtde(pose_from_matrix(pose_base)), self.speed, self.acceleration, float(duration),
                            self.lookahead_time, self.gain)

    def command(self, command: ArmCommand) -> None:
        self._require()
        goal = self._world_to_base @ pose_to_matrix(command.pose)
        if self.stream_hz is None:
            self._servo(goal, self.command_period)
        else:
            now = time.monotonic()
            with self._lock:
                start = self._interp(now) if self._interp is not None else self.tcp_in_base()
                self._interp = _Interpolator(start, goal, now, self.command_period)
            if self._stream is None:
                self._stream_stop.clear()
                self._stream = threading.Thread(target=self._stream_loop, name=f"{self.name}-servo", daemon=True)
                self._stream.start()
        if self.gripper is not None and (
            self._last_gripper is None or abs(command.gripper - self._last_gripper) >= self.gripper_deadband
        ):
            self.gripper.command(command.gripper)
            self._last_gripper = command.gripper

    def _stream_loop(self) -> None:
        period = 1.0 / float(self.stream_hz)  # type: ignore[arg-type]
        next_t = time.monotonic()
        try:
            while not self._stream_stop.is_set():
                with self._lock:
                    interp = self._interp
                if interp is not None:
                    self._servo(interp(time.monotonic()), period)
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stream_stop.wait(delay)
                else:
                    next_t = time.monotonic()
        except BaseException as exc:  # surfaced by the next command(); the arm is stopped here
            self._stream_error = exc
            log.error("servo stream of %s failed: %s", self.name, exc)
            try:
                self.control.servoStop(self.stop_deceleration)
            except Exception:  # pragma: no cover - best effort
                pass

    def move_to(self, pose: SE3, *, speed: float | None = None, acceleration: float | None = None) -> None:
        """Blocking straight-line move (``moveL``) to a world-frame TCP pose, e.g. a home pose before an episode."""
        self._require()
        self.stop()
        goal = self._world_to_base @ pose_to_matrix(pose)
        self.control.moveL(pose_to_rtde(pose_from_matrix(goal)), self.speed if speed is None else float(speed),
                           self.acceleration if acceleration is None else float(acceleration), False)

    def stop(self) -> None:
        """End the servo stream and decelerate (``servoStop``); safe to call repeatedly and when not connected."""
        self._stream_stop.set()
        stream, self._stream = self._stream, None
        if stream is not None and stream is not threading.current_thread():
            stream.join(timeout=1.0)
        with self._lock:
            self._interp = None
        if self.control is not None:
            self.control.servoStop(self.stop_deceleration)
