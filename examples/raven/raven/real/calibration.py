"""The camera calibration file: every camera and arm base in one world frame, read, validated and written.

The file (YAML for ``.yaml``/``.yml``, JSON for ``.json``) ties every camera and every arm base to one world frame::

    format: raven-calibration
    version: 1
    timestamp: "2026-12-14T18:00:00+00:00"       # when the file was written
    robots:
      robot0:
        base_to_world: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    cameras:
      agentview:                                 # a camera fixed in the world
        model: pinhole                           # pinhole | fisheye
        image_size: [640, 480]                   # width, height in pixels
        intrinsics: [[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]]
        distortion: [0.0, 0.0, 0.0, 0.0, 0.0]    # pinhole: OpenCV coefficients (0, 4, 5, 8, 12 or 14 of them)
        extrinsics: [[...4x4 camera-to-world...]]
        timestamp: "2026-12-14T17:40:00+00:00"
        reprojection_error_px: 0.21              # optional
      wrist:                                     # a camera on the arm's wrist
        model: fisheye                           # Kannala-Brandt, OpenCV cv2.fisheye: k1..k4
        image_size: [1280, 720]
        intrinsics: [[...]]
        distortion: [k1, k2, k3, k4]
        hand_eye: [[...4x4 camera-to-TCP...]]    # instead of extrinsics
        robot: robot0                            # whose TCP the camera rides on
        timestamp: "..."

Conventions: camera frames are OpenCV's (x right, y down, z forward); pixel centres are at integer coordinates; all
transforms are *frame-to-parent* (camera-to-world, camera-to-TCP, base-to-world), metres.

A pinhole camera with non-zero distortion is undistorted by its backend before the frame reaches the policy
(:class:`raven.real.calibrate.Undistorter`), so the observation is a distortion-free pinhole image with the same
``K``; a fisheye camera keeps its image and passes ``k1..k4`` to the policy, which models the fisheye rays itself.

The OpenCV procedures that produce the entries of this file (intrinsics from board images, board poses, hand-eye)
are in :mod:`raven.real.calibrate`; this module needs numpy only (and PyYAML for YAML files).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from raven.atomic import atomic_write_text

__all__ = [
    "CALIBRATION_MODELS",
    "CALIBRATION_FORMAT",
    "CALIBRATION_VERSION",
    "Calibration",
    "CalibrationError",
    "CameraCalibration",
    "check_fisheye_monotonic",
    "check_transform",
    "now_timestamp",
]

CALIBRATION_FORMAT = "raven-calibration"
CALIBRATION_VERSION = 1
#: The camera models a calibration file holds, and OpenCV calibrates (``cv2.calibrateCamera``, ``cv2.fisheye``).
CALIBRATION_MODELS = ("pinhole", "fisheye")
_PINHOLE_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)
_ORTHO_TOL = 1e-6


class CalibrationError(ValueError):
    """A calibration file or a calibration result is invalid, or does not fit the camera it is used with."""


def now_timestamp() -> str:
    """The current UTC time as an ISO 8601 string (seconds precision)."""
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


# --------------------------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------------------------


def _matrix(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{where}: expected a {shape} array of numbers, got {value!r}") from exc
    if arr.shape != shape:
        raise CalibrationError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{where}: all entries must be finite, got {arr.tolist()}")
    return arr


def check_transform(value: Any, where: str) -> np.ndarray:
    """``value`` as a float64 (4, 4) rigid transform; :class:`CalibrationError` naming ``where`` otherwise."""
    m = _matrix(value, (4, 4), where)
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise CalibrationError(f"{where}: the last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > _ORTHO_TOL:
        raise CalibrationError(f"{where}: the rotation block is not orthonormal (max |R^T R - I| = {err:.2e})")
    if np.linalg.det(r) <= 0:
        raise CalibrationError(f"{where}: the rotation block has a negative determinant (a reflection)")
    return m


def _intrinsics(value: Any, where: str, image_size: tuple[int, int]) -> np.ndarray:
    k = _matrix(value, (3, 3), where)
    if not np.allclose(k[2], [0.0, 0.0, 1.0], atol=1e-12) or abs(k[1, 0]) > 1e-12:
        raise CalibrationError(f"{where}: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise CalibrationError(f"{where}: focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}")
    w, h = image_size
    if not (-0.5 <= k[0, 2] <= w - 0.5 and -0.5 <= k[1, 2] <= h - 0.5):
        raise CalibrationError(
            f"{where}: the principal point ({k[0, 2]}, {k[1, 2]}) lies outside the {w}x{h} image"
        )
    return k


def _image_size(value: Any, where: str) -> tuple[int, int]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in value)
    ):
        raise CalibrationError(f"{where}: expected [width, height] as two positive integers, got {value!r}")
    return int(value[0]), int(value[1])


def _timestamp(value: Any, where: str) -> str:
    if isinstance(value, _dt.datetime):
        return value.isoformat()
    if not isinstance(value, str):
        raise CalibrationError(f"{where}: expected an ISO 8601 date-time string, got {value!r}")
    try:
        _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError as exc:
        raise CalibrationError(f"{where}: expected an ISO 8601 date-time string, got {value!r}") from exc
    return value


def check_fisheye_monotonic(intrinsics: Any, distortion: Any, image_size: tuple[int, int]) -> float:
    """Check that a Kannala-Brandt lens maps ray angles to image radii one-to-one over the whole image.

    ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`` must increase with ``theta`` until
    it reaches the normalised radius of the farthest image corner; otherwise those pixels have no unique ray.

    Args:
        intrinsics: (3, 3).
        distortion: (4,) ``k1..k4``.
        image_size: ``(width, height)``.

    Returns:
        The ray angle (radians) of the farthest image corner.

    Raises:
        CalibrationError: the polynomial is not monotonic over the image.
    """
    k = np.asarray(intrinsics, dtype=np.float64)
    d = np.asarray(distortion, dtype=np.float64).reshape(-1)
    if d.shape != (4,):
        raise CalibrationError(f"distortion: a fisheye camera needs 4 coefficients k1..k4, got {d.shape[0]}")
    w, h = image_size
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    x = (corners[:, 0] - k[0, 2]) / k[0, 0]
    y = (corners[:, 1] - k[1, 2]) / k[1, 1]
    r_max = float(np.sqrt(x**2 + y**2).max())
    theta = np.linspace(0.0, math.pi, 20001)
    t2 = theta**2
    theta_d = theta * (1 + d[0] * t2 + d[1] * t2**2 + d[2] * t2**3 + d[3] * t2**4)
    slope = 1 + 3 * d[0] * t2 + 5 * d[1] * t2**2 + 7 * d[2] * t2**3 + 9 * d[3] * t2**4
    bad = np.nonzero(slope <= 0)[0]
    first_bad = int(bad[0]) if bad.size else theta.size
    reach = np.nonzero(theta_d[:first_bad] >= r_max)[0]
    if reach.size == 0:
        if first_bad < theta.size:
            raise CalibrationError(
                f"distortion: the fisheye polynomial {d.tolist()} stops increasing at theta = "
                f"{theta[first_bad]:.3f} rad (theta_d = {theta_d[first_bad]:.3f}) before it covers the image corners "
                f"(normalised radius {r_max:.3f}): the calibration is invalid for this image size"
            )
        raise CalibrationError(
            f"distortion: the image corners (normalised radius {r_max:.3f}) lie beyond a 180 degree ray angle "
            f"for the fisheye polynomial {d.tolist()}"
        )
    return float(theta[reach[0]])


# --------------------------------------------------------------------------------------------------------------
# the file format
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraCalibration:
    """The calibration of one camera.

    Attributes:
        name: camera name (the key in the observation dict).
        model: ``"pinhole"`` or ``"fisheye"``.
        image_size: ``(width, height)`` in pixels the intrinsics hold for.
        intrinsics: float64 (3, 3).
        distortion: float64 ``(n,)``: OpenCV coefficients for a pinhole, ``k1..k4`` for a fisheye.
        extrinsics: float64 (4, 4) camera-to-world for a fixed camera, else ``None``.
        hand_eye: float64 (4, 4) camera-to-TCP for a wrist camera, else ``None``.
        robot: name of the arm carrying a wrist camera.
        timestamp: ISO 8601 time of the calibration.
        reprojection_error_px: RMS reprojection error of the intrinsics calibration, if known.
    """

    name: str
    model: str
    image_size: tuple[int, int]
    intrinsics: np.ndarray
    distortion: np.ndarray
    timestamp: str
    extrinsics: np.ndarray | None = None
    hand_eye: np.ndarray | None = None
    robot: str = "robot0"
    reprojection_error_px: float | None = None

    def __post_init__(self) -> None:
        where = f"cameras.{self.name}"
        if self.model not in CALIBRATION_MODELS:
            raise CalibrationError(f"{where}.model: expected 'pinhole' or 'fisheye', got {self.model!r}")
        size = _image_size(self.image_size, f"{where}.image_size")
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "intrinsics", _intrinsics(self.intrinsics, f"{where}.intrinsics", size))
        dist = np.asarray([] if self.distortion is None else self.distortion, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(dist)):
            raise CalibrationError(f"{where}.distortion: all entries must be finite, got {dist.tolist()}")
        if self.model == "fisheye":
            if dist.shape != (4,):
                raise CalibrationError(
                    f"{where}.distortion: a fisheye camera needs 4 coefficients k1..k4, got {dist.shape[0]}"
                )
            try:
                check_fisheye_monotonic(self.intrinsics, dist, size)
            except CalibrationError as exc:
                raise CalibrationError(f"{where}.{exc}") from None
        elif dist.shape[0] not in _PINHOLE_DIST_LENGTHS:
            raise CalibrationError(
                f"{where}.distortion: a pinhole camera takes {_PINHOLE_DIST_LENGTHS} OpenCV coefficients, "
                f"got {dist.shape[0]}"
            )
        object.__setattr__(self, "distortion", dist)
        if (self.extrinsics is None) == (self.hand_eye is None):
            raise CalibrationError(
                f"{where}: give exactly one of 'extrinsics' (camera-to-world, a fixed camera) and 'hand_eye' "
                "(camera-to-TCP, a wrist camera)"
            )
        if self.extrinsics is not None:
            object.__setattr__(self, "extrinsics", check_transform(self.extrinsics, f"{where}.extrinsics"))
        if self.hand_eye is not None:
            object.__setattr__(self, "hand_eye", check_transform(self.hand_eye, f"{where}.hand_eye"))
        if not isinstance(self.robot, str) or not self.robot:
            raise CalibrationError(f"{where}.robot: expected a robot name, got {self.robot!r}")
        object.__setattr__(self, "timestamp", _timestamp(self.timestamp, f"{where}.timestamp"))
        if self.reprojection_error_px is not None:
            e = self.reprojection_error_px
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not (math.isfinite(e) and e >= 0):
                raise CalibrationError(f"{where}.reprojection_error_px: expected a number >= 0, got {e!r}")

    @property
    def mount(self) -> str:
        """``"fixed"`` (extrinsics given) or ``"wrist"`` (hand-eye transform given)."""
        return "fixed" if self.extrinsics is not None else "wrist"

    @property
    def needs_undistortion(self) -> bool:
        """A pinhole camera with non-zero distortion: its backend undistorts frames (:class:`~raven.real.calibrate.Undistorter`)."""
        return self.model == "pinhole" and bool(np.any(self.distortion != 0))

    @property
    def obs_distortion(self) -> np.ndarray | None:
        """The ``distortion`` entry of an observation: ``k1..k4`` for a fisheye, ``None`` for a pinhole."""
        return self.distortion.copy() if self.model == "fisheye" else None

    def camera_model(self) -> Any:
        """This camera as a :mod:`geotok.cameras` model (fisheye: the Kannala-Brandt model with ``k1..k4``).

        A pinhole camera is returned distortion-free: its frames are undistorted before use (:class:`~raven.real.calibrate.Undistorter`).
        """
        from geotok.cameras import camera_from_parameters

        w, h = self.image_size
        return camera_from_parameters(self.model, self.intrinsics, self.obs_distortion, width=w, height=h)

    def check_image_size(self, width: int, height: int) -> None:
        """Raise :class:`CalibrationError` when the camera delivers another resolution than calibrated."""
        if (int(width), int(height)) != self.image_size:
            cw, ch = self.image_size
            raise CalibrationError(
                f"camera {self.name!r} delivers {width}x{height} images but its calibration is for {cw}x{ch} "
                f"(calibrated {self.timestamp}): set the camera to {cw}x{ch} or recalibrate it at {width}x{height}"
            )

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "model": self.model,
            "image_size": list(self.image_size),
            "intrinsics": self.intrinsics.tolist(),
            "distortion": self.distortion.tolist(),
        }
        if self.extrinsics is not None:
            out["extrinsics"] = self.extrinsics.tolist()
        else:
            out["hand_eye"] = self.hand_eye.tolist()  # type: ignore[union-attr]
            out["robot"] = self.robot
        out["timestamp"] = self.timestamp
        if self.reprojection_error_px is not None:
            out["reprojection_error_px"] = float(self.reprojection_error_px)
        return out

    @classmethod
    def from_dict(cls, name: str, data: Mapping[str, Any]) -> CameraCalibration:
        where = f"cameras.{name}"
        if not isinstance(data, Mapping):
            raise CalibrationError(f"{where}: expected a mapping, got {type(data).__name__}")
        known = {"model", "image_size", "intrinsics", "distortion", "extrinsics", "hand_eye", "robot", "timestamp",
                 "reprojection_error_px"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise CalibrationError(f"{where}: unknown keys {unknown}; known keys are {sorted(known)}")
        for key in ("model", "image_size", "intrinsics", "timestamp"):
            if key not in data:
                raise CalibrationError(f"{where}: the key {key!r} is missing")
        return cls(
            name=name,
            model=data["model"],
            image_size=data["image_size"],
            intrinsics=data["intrinsics"],
            distortion=data.get("distortion", []),
            extrinsics=data.get("extrinsics"),
            hand_eye=data.get("hand_eye"),
            robot=data.get("robot", "robot0"),
            timestamp=data["timestamp"],
            reprojection_error_px=data.get("reprojection_error_px"),
        )


@dataclass(frozen=True)
class Calibration:
    """All cameras and arm bases of one setup in one world frame (see the module docstring for the file)."""

    cameras: Mapping[str, CameraCalibration]
    base_to_world: Mapping[str, np.ndarray] = field(default_factory=dict)
    timestamp: str = field(default_factory=now_timestamp)

    def __post_init__(self) -> None:
        for name, cam in self.cameras.items():
            if not isinstance(cam, CameraCalibration) or cam.name != name:
                raise CalibrationError(f"cameras.{name}: expected a CameraCalibration named {name!r}")
        object.__setattr__(
            self,
            "base_to_world",
            {r: check_transform(m, f"robots.{r}.base_to_world") for r, m in dict(self.base_to_world).items()},
        )
        object.__setattr__(self, "timestamp", _timestamp(self.timestamp, "timestamp"))

    def camera(self, name: str, image_size: tuple[int, int] | None = None) -> CameraCalibration:
        """The calibration of camera ``name``, checked against the resolution it delivers when given."""
        if name not in self.cameras:
            raise CalibrationError(
                f"the calibration has no camera {name!r}; it calibrates {sorted(self.cameras)}"
            )
        cam = self.cameras[name]
        if image_size is not None:
            cam.check_image_size(*image_size)
        return cam

    def robot_base(self, robot: str) -> np.ndarray:
        """float64 (4, 4) base-to-world of ``robot`` (identity when the file gives none)."""
        return self.base_to_world.get(robot, np.eye(4)).copy()

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "timestamp": self.timestamp,
            "robots": {r: {"base_to_world": m.tolist()} for r, m in self.base_to_world.items()},
            "cameras": {n: c.to_dict() for n, c in self.cameras.items()},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        if not isinstance(data, Mapping):
            raise CalibrationError(f"a calibration must be a mapping, got {type(data).__name__}")
        if data.get("format") != CALIBRATION_FORMAT:
            raise CalibrationError(f"format: expected {CALIBRATION_FORMAT!r}, got {data.get('format')!r}")
        if data.get("version") != CALIBRATION_VERSION:
            raise CalibrationError(
                f"version: this code reads version {CALIBRATION_VERSION}, got {data.get('version')!r}"
            )
        unknown = sorted(set(data) - {"format", "version", "timestamp", "robots", "cameras"})
        if unknown:
            raise CalibrationError(f"unknown top-level keys {unknown}")
        cams = data.get("cameras")
        if not isinstance(cams, Mapping) or not cams:
            raise CalibrationError("cameras: expected a non-empty mapping of camera name -> calibration")
        robots = data.get("robots") or {}
        if not isinstance(robots, Mapping):
            raise CalibrationError(f"robots: expected a mapping, got {type(robots).__name__}")
        bases = {}
        for r, entry in robots.items():
            if not isinstance(entry, Mapping) or "base_to_world" not in entry:
                raise CalibrationError(f"robots.{r}: expected a mapping with 'base_to_world'")
            bases[str(r)] = entry["base_to_world"]
        if "timestamp" not in data:
            raise CalibrationError("timestamp: the key is missing")
        return cls(
            cameras={str(n): CameraCalibration.from_dict(str(n), c) for n, c in cams.items()},
            base_to_world=bases,
            timestamp=data["timestamp"],
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """Read and validate a calibration file (``.yaml``/``.yml`` or ``.json``)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"calibration file {str(path)!r} does not exist")
        text = path.read_text()
        try:
            if path.suffix.lower() == ".json":
                data = json.loads(text)
            elif path.suffix.lower() in (".yaml", ".yml"):
                import yaml

                data = yaml.safe_load(text)
            else:
                raise CalibrationError(f"calibration file {str(path)!r}: expected a .yaml, .yml or .json file")
        except (json.JSONDecodeError, ValueError) as exc:
            if isinstance(exc, CalibrationError):
                raise
            raise CalibrationError(f"calibration file {str(path)!r} is not valid: {exc}") from exc
        except Exception as exc:  # yaml.YAMLError
            raise CalibrationError(f"calibration file {str(path)!r} is not valid YAML: {exc}") from exc
        try:
            return cls.from_dict(data)
        except CalibrationError as exc:
            raise CalibrationError(f"calibration file {str(path)!r}: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the file atomically (temp file in the same directory, fsync, ``os.replace``)."""
        path = Path(path)
        data = self.to_dict()
        if path.suffix.lower() == ".json":
            text = json.dumps(data, indent=2) + "\n"
        elif path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
        else:
            raise CalibrationError(f"calibration file {str(path)!r}: expected a .yaml, .yml or .json file")
        atomic_write_text(path, text)
        return path
