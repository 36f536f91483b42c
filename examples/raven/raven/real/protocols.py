"""Hardware interfaces of the real RAVEN setup: small protocols for an arm, a camera and a teleoperation device.

Every backend (the UR5 over ``ur-rtde``, the Robotiq gripper, a RealSense, a UVC/OpenCV camera, and the
robosuite backend used in tests) implements these protocols, so the control loop
(:mod:`raven.real.control_loop`) and the recorder (:mod:`raven.real.recorder`) never see which one runs.

Conventions (``DESIGN.md``):

- Poses are *frame-to-world* :class:`~geotok.groups.SE3` elements, float64, shape ``()``.
  The arm's pose is the tool centre point (TCP) in the world frame; a camera's extrinsics are camera-to-world in the
  OpenCV camera frame (x right, y down, z forward).
- Images are RGB uint8 ``(H, W, 3)``, row 0 at the top (OpenCV orientation); pixel centres at integer coordinates.
- Gripper commands follow robosuite: ``-1`` open, ``+1`` closed.
- Timestamps are seconds on the host's :func:`time.monotonic` clock, taken when the data arrived on the host, so
  frames of different cameras and the arm's state compare directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from geotok.cameras import CAMERA_MODELS
from geotok.groups import SE3

__all__ = [
    "Arm",
    "ArmCommand",
    "ArmState",
    "Camera",
    "CameraFrame",
    "ExtrinsicsSource",
    "FixedExtrinsics",
    "HandEyeExtrinsics",
    "Teleop",
    "TeleopCommand",
    "pose_from_matrix",
    "pose_to_matrix",
]

def pose_from_matrix(matrix: Any, *, name: str = "matrix") -> SE3:
    """A float64 :class:`SE3` of shape ``()`` from a homogeneous ``(4, 4)`` array (validated)."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) homogeneous transform, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite, got {m.tolist()}")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name} must have last row [0, 0, 0, 1], got {m[3].tolist()}")
    import torch

    return SE3.from_matrix(torch.from_numpy(m.copy()))


def pose_to_matrix(pose: SE3) -> np.ndarray:
    """The float64 ``(4, 4)`` numpy matrix of a single :class:`SE3` pose."""
    if not isinstance(pose, SE3):
        raise TypeError(f"pose must be a geotok.groups.SE3, got {type(pose).__name__}")
    if tuple(pose.shape) != ():
        raise ValueError(f"pose must be a single transform (shape ()), got shape {tuple(pose.shape)}")
    return pose.as_matrix().detach().cpu().double().numpy().copy()


@dataclass(frozen=True)
class ArmState:
    """What an arm reports at one instant.

    Attributes:
        pose: TCP-to-world transform, float64 :class:`SE3` of shape ``()``.
        gripper: float64 ``(G,)`` gripper state; the real backends report one number, the opening in
            ``[-1 (open), +1 (closed)]``; the simulation reports robosuite's joint positions.
        timestamp: host monotonic time in seconds when the state was read.
    """

    pose: SE3
    gripper: np.ndarray
    timestamp: float

    @property
    def matrix(self) -> np.ndarray:
        """float64 ``(4, 4)`` TCP-to-world."""
        return pose_to_matrix(self.pose)

    @property
    def eef_pos(self) -> np.ndarray:
        """float64 ``(3,)`` TCP position in the world frame."""
        return self.matrix[:3, 3].copy()

    @property
    def eef_quat_wxyz(self) -> np.ndarray:
        """float64 ``(4,)`` TCP orientation as a unit quaternion (w, x, y, z), ``w >= 0``."""
        _, q = self.pose.to_pos_quat_wxyz()
        return q.detach().cpu().double().numpy().copy()

    def to_obs(self) -> dict[str, np.ndarray]:
        """The robot entry of the RAVEN observation dict (``DESIGN.md``)."""
        return {
            "eef_pos": self.eef_pos,
            "eef_quat_wxyz": self.eef_quat_wxyz,
            "gripper": np.asarray(self.gripper, dtype=np.float64).reshape(-1).copy(),
        }


@dataclass(frozen=True)
class ArmCommand:
    """An absolute Cartesian target for the TCP.

    Attributes:
        pose: target TCP-to-world, float64 :class:`SE3` of shape ``()``.
        gripper: ``-1`` open .. ``+1`` closed.
    """

    pose: SE3
    gripper: float

    @classmethod
    def from_action(cls, action: dict[str, Any]) -> ArmCommand:
        """From one arm's entry of a RAVEN action dict.

        Args:
            action: ``{"target_pos": (3,), "target_quat_wxyz": (4,), "gripper": (1,)}``, world frame.
        """
        import torch

        for key in ("target_pos", "target_quat_wxyz", "gripper"):
            if key not in action:
                raise ValueError(f"action must have the key {key!r}, got keys {sorted(action)}")
        pos = np.asarray(action["target_pos"], dtype=np.float64).reshape(-1)
        quat = np.asarray(action["target_quat_wxyz"], dtype=np.float64).reshape(-1)
        grip = np.asarray(action["gripper"], dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or quat.shape != (4,) or grip.shape != (1,):
            raise ValueError(
                "action must hold target_pos (3,), target_quat_wxyz (4,) and gripper (1,), got shapes "
                f"{pos.shape}, {quat.shape}, {grip.shape}"
            )
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.all(np.isfinite(grip))):
            raise ValueError(f"action must be finite, got {pos.tolist()}, {quat.tolist()}, {grip.tolist()}")
        norm = float(np.linalg.norm(quat))
        if not 0.5 < norm < 1.5:
            raise ValueError(f"action target_quat_wxyz must be close to unit norm, got norm {norm:.4g}")
        pose = SE3.from_pos_quat_wxyz(torch.from_numpy(pos), torch.from_numpy(quat / norm))
        return cls(pose=pose, gripper=float(grip[0]))

    def to_action(self) -> dict[str, np.ndarray]:
        """One arm's entry of a RAVEN action dict (float64 numpy)."""
        p, q = self.pose.to_pos_quat_wxyz()
        return {
            "target_pos": p.detach().cpu().double().numpy().copy(),
            "target_quat_wxyz": q.detach().cpu().double().numpy().copy(),
            "gripper": np.array([self.gripper], dtype=np.float64),
        }


@dataclass(frozen=True)
class CameraFrame:
    """One timestamped image with the camera parameters it was taken with.

    Attributes:
        rgb: uint8 ``(H, W, 3)``, RGB, row 0 at the top.
        timestamp: host monotonic time in seconds when the frame arrived.
        intrinsics: float64 ``(3, 3)``.
        extrinsics: float64 ``(4, 4)`` camera-to-world (OpenCV camera frame) at the time of the frame.
        model: ``"pinhole"`` or ``"fisheye"`` (Kannala-Brandt, OpenCV's ``cv2.fisheye``).
        distortion: float64 ``(4,)`` fisheye ``k1..k4``, or ``None`` for a pinhole (distortion-free) image.
        index: frame counter of the source (for diagnostics).
    """

    rgb: np.ndarray
    timestamp: float
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    model: str
    distortion: np.ndarray | None = None
    index: int = 0

    def __post_init__(self) -> None:
        rgb = self.rgb
        if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            desc = f"{rgb.dtype} {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
            raise ValueError(f"rgb must be a uint8 (H, W, 3) array, got {desc}")
        if np.shape(self.intrinsics) != (3, 3):
            raise ValueError(f"intrinsics must be (3, 3), got {np.shape(self.intrinsics)}")
        if np.shape(self.extrinsics) != (4, 4):
            raise ValueError(f"extrinsics must be (4, 4), got {np.shape(self.extrinsics)}")
        if self.model not in CAMERA_MODELS:
            raise ValueError(f"model: expected one of {sorted(CAMERA_MODELS)} (geotok.cameras), got {self.model!r}")
        if self.model == "fisheye" and (self.distortion is None or np.shape(self.distortion) != (4,)):
            raise ValueError(f"a fisheye frame needs distortion (4,) k1..k4, got {self.distortion!r}")

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[0])

    def to_obs(self) -> dict[str, Any]:
        """The camera entry of the RAVEN observation dict (``DESIGN.md``)."""
        return {
            "rgb": self.rgb,
            "intrinsics": np.asarray(self.intrinsics, dtype=np.float64).copy(),
            "extrinsics": np.asarray(self.extrinsics, dtype=np.float64).copy(),
            "model": self.model,
            "distortion": None if self.distortion is None else np.asarray(self.distortion, dtype=np.float64).copy(),
        }

    def camera_model(self) -> Any:
        """The frame's camera as a :mod:`geotok.cameras` model (the class its ``model`` names)."""
        from geotok.cameras import camera_from_parameters

        w, h = self.image_size
        return camera_from_parameters(
            model=self.model,
            intrinsics=np.asarray(self.intrinsics, dtype=np.float64),
            distortion=None if self.distortion is None else np.asarray(self.distortion, dtype=np.float64),
            width=w,
            height=h,
        )


@dataclass(frozen=True)
class TeleopCommand:
    """One reading of a teleoperation device.

    A device either moves the target by a *delta* (keyboard, SpaceMouse) or gives an *absolute* TCP target
    (a GELLO-style leader arm through its forward kinematics).

    Attributes:
        delta_pos: float64 ``(3,)`` translation of the target in metres, world frame.
        delta_rotvec: float64 ``(3,)`` rotation of the target (rotation vector, radians), world frame, about the
            target's own position.
        absolute_pose: target TCP-to-world (:class:`SE3`), or ``None`` for a delta device.
        gripper: ``-1`` open .. ``+1`` closed, or ``None`` to keep the current command.
        events: names of discrete events: ``"start"``, ``"stop"`` (end the episode and keep it), ``"discard"``
            (end it and drop it), ``"success"`` (mark the episode a success), ``"quit"``.
    """

    delta_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    delta_rotvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    absolute_pose: SE3 | None = None
    gripper: float | None = None
    events: frozenset[str] = frozenset()


class ExtrinsicsSource(Protocol):
    """Where a camera's camera-to-world transform comes from."""

    def __call__(self) -> np.ndarray:
        """float64 ``(4, 4)`` camera-to-world now."""
        ...


class FixedExtrinsics:
    """Extrinsics of a camera fixed in the world (from the calibration file)."""

    def __init__(self, camera_to_world: Any) -> None:
        self.camera_to_world = pose_to_matrix(pose_from_matrix(camera_to_world, name="camera_to_world"))

    def __call__(self) -> np.ndarray:
        return self.camera_to_world.copy()


class HandEyeExtrinsics:
    """Extrinsics of a wrist camera: the arm's current TCP pose composed with the hand-eye transform.

    ``camera_to_world = tcp_to_world @ camera_to_tcp`` where ``camera_to_tcp`` is the result of the hand-eye
    calibration (:func:`raven.real.calibrate.calibrate_hand_eye`).

    Args:
        arm_pose: callable returning the arm's current TCP-to-world (4, 4) or :class:`SE3`.
        camera_to_tcp: float64 (4, 4).
    """

    def __init__(self, arm_pose: Callable[[], Any], camera_to_tcp: Any) -> None:
        if not callable(arm_pose):
            raise TypeError(f"arm_pose must be callable, got {type(arm_pose).__name__}")
        self.arm_pose = arm_pose
        self.camera_to_tcp = pose_to_matrix(pose_from_matrix(camera_to_tcp, name="camera_to_tcp"))

    def __call__(self) -> np.ndarray:
        tcp = self.arm_pose()
        tcp_m = pose_to_matrix(tcp) if isinstance(tcp, SE3) else np.asarray(tcp, dtype=np.float64)
        return tcp_m @ self.camera_to_tcp


class _ContextManager:
    """``with backend:`` connects on entry and closes on exit (also on an exception)."""

    def connect(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __enter__(self) -> Any:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


@runtime_checkable
class Arm(Protocol):
    """A robot arm with a gripper, commanded by absolute Cartesian TCP targets in the world frame."""

    name: str

    def connect(self) -> None:
        """Open the connection (idempotent)."""
        ...

    def close(self) -> None:
        """Stop the arm and release the connection (idempotent)."""
        ...

    def read_state(self) -> ArmState:
        """The current TCP pose and gripper state."""
        ...

    def command(self, command: ArmCommand) -> None:
        """Stream one Cartesian target (non-blocking; the arm tracks it until the next command)."""
        ...

    def stop(self) -> None:
        """Stop all motion now and leave nothing commanded; safe to call at any time, also repeatedly."""
        ...

    def __enter__(self) -> Any: ...

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """A calibrated RGB camera."""

    name: str

    def connect(self) -> None:
        """Open the device and start streaming (idempotent)."""
        ...

    def close(self) -> None:
        """Stop streaming and release the device (idempotent)."""
        ...

    def grab(self) -> CameraFrame:
        """The most recent frame with its parameters; raises ``RuntimeError`` when no frame has arrived yet."""
        ...

    def __enter__(self) -> Any: ...

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None: ...


@runtime_checkable
class Teleop(Protocol):
    """A teleoperation device (keyboard, SpaceMouse, GELLO-style leader arm, a script in tests)."""

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def read(self) -> TeleopCommand:
        """What the operator did since the last call (non-blocking)."""
        ...

    def __enter__(self) -> Any: ...

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None: ...
