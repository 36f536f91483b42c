"""Intel RealSense colour camera backend on ``pyrealsense2`` (``pip install pyrealsense2``; needs libusb-1.0).

``pyrealsense2`` is imported when the camera connects, never at import time.

The colour stream is configured as RGB8 at the calibrated resolution. Intrinsics come from the calibration file
by default (``intrinsics="calibration"``), or from the device's factory calibration (``intrinsics="device"``: the
stream profile's ``get_intrinsics()``: ``fx, fy, ppx, ppy, width, height, model, coeffs``); the extrinsics always
come from the calibration file (the camera-to-world transform, or the hand-eye transform for a wrist camera).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from .calibrate import Undistorter
from .calibration import CalibrationError, CameraCalibration
from .protocols import CameraFrame, ExtrinsicsSource, _ContextManager
from .streaming import LatestFrameReader

__all__ = ["RealSenseCamera", "connected_serials", "import_realsense", "intrinsics_from_realsense"]

log = logging.getLogger(__name__)


def import_realsense() -> Any:
    """The ``pyrealsense2`` module, with a clear error when it is missing."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the RealSense backend needs the 'pyrealsense2' package (pip install pyrealsense2) and the system "
            f"library libusb-1.0 (apt-get install libusb-1.0-0): {exc}"
        ) from exc
    return rs


def intrinsics_from_realsense(intr: Any) -> dict[str, Any]:
    """Camera parameters from a ``pyrealsense2.intrinsics``.

    Returns:
        ``{"model": "pinhole" | "fisheye", "intrinsics": (3, 3), "distortion": (5,) or (4,), "image_size": (W, H)}``;
        a pinhole's distortion is OpenCV's ``k1, k2, p1, p2, k3`` (all zeros for an undistorted stream).

    Raises:
        CalibrationError: a distortion model that has no OpenCV equivalent with non-zero coefficients.
    """
    k = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]], dtype=np.float64)
    coeffs = np.asarray(list(intr.coeffs), dtype=np.float64)
    name = str(intr.model).split(".")[-1]
    size = (int(intr.width), int(intr.height))
    if name == "kannala_brandt4":
        return {"model": "fisheye", "intrinsics": k, "distortion": coeffs[:4], "image_size": size}
    if name in ("none", "brown_conrady", "modified_brown_conrady") or not np.any(coeffs):
        dist = np.zeros(5) if name == "none" else coeffs[:5]
        return {"model": "pinhole", "intrinsics": k, "distortion": dist, "image_size": size}
    raise CalibrationError(
        f"the RealSense stream uses the distortion model {name!r} with coefficients {coeffs.tolist()}, which has no "
        "OpenCV equivalent here: calibrate the camera and use intrinsics='calibration'"
    )


def connected_serials(rs: Any) -> list[str]:
    """Serial numbers of the RealSense devices connected now."""
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


class RealSenseCamera(_ContextManager):
    """A RealSense colour stream as a :class:`~raven.real.protocols.Camera`.

    Args:
        name: camera name in observations.
        calibration: this camera's :class:`~raven.real.calibration.CameraCalibration`.
        extrinsics: camera-to-world source (:class:`~raven.real.protocols.FixedExtrinsics` or
            :class:`~raven.real.protocols.HandEyeExtrinsics`).
        serial: the device's serial number (``None``: the first device).
        fps: colour frame rate.
        intrinsics: ``"calibration"`` or ``"device"``.
        timeout_ms: ``wait_for_frames`` timeout.
        first_frame_timeout: seconds :meth:`connect` waits for the first frame.
        pipeline: a ``pyrealsense2.pipeline``-like object to use instead of a new one (tests).
    """

    def __init__(
        self,
        name: str,
        calibration: CameraCalibration,
        extrinsics: ExtrinsicsSource,
        *,
        serial: str | None = None,
        fps: int = 30,
        intrinsics: str = "calibration",
        timeout_ms: int = 1000,
        first_frame_timeout: float = 5.0,
        pipeline: Any = None,
    ) -> None:
        if intrinsics not in ("calibration", "device"):
            raise ValueError(f"intrinsics must be 'calibration' or 'device', got {intrinsics!r}")
        if calibration.model != "pinhole" and intrinsics == "calibration":
            log.info("RealSense %s calibrated as %s", name, calibration.model)
        self.name = name
        self.calibration = calibration
        self.extrinsics = extrinsics
        self.serial, self.fps, self.intrinsics_source = serial, int(fps), intrinsics
        self.timeout_ms, self.first_frame_timeout = int(timeout_ms), float(first_frame_timeout)
        self._pipeline_override = pipeline
        self.pipeline: Any = None
        self.device_parameters: dict[str, Any] | None = None
        self._params: dict[str, Any] | None = None
        self._undistort: Undistorter | None = None
        self._reader: LatestFrameReader | None = None

    def connect(self) -> None:
        if self.pipeline is not None:
            return
        rs = import_realsense()
        width, height = self.calibration.image_size
        if self._pipeline_override is None:
            serials = connected_serials(rs)
            if not serials or (self.serial and str(self.serial) not in serials):
                which = f"serial {self.serial}" if self.serial else "any serial"
                raise ConnectionError(
                    f"cannot start the RealSense camera {self.name!r} ({which}) at {width}x{height} RGB8 {self.fps} "
                    f"fps: connected RealSense devices: {serials or 'none'}"
                )
        pipeline = self._pipeline_override if self._pipeline_override is not None else rs.pipeline()
        config = rs.config()
        if self.serial:
            config.enable_device(str(self.serial))
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, self.fps)
        try:
            profile = pipeline.start(config)
        except RuntimeError as exc:
            which = f"serial {self.serial}" if self.serial else "any serial"
            raise ConnectionError(
                f"cannot start the RealSense camera {self.name!r} ({which}) at {width}x{height} RGB8 {self.fps} fps: "
                f"{exc}"
            ) from exc
        self.pipeline = pipeline
        try:
            stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
            self.device_parameters = intrinsics_from_realsense(stream.get_intrinsics())
            self._configure(self.device_parameters)
            self._reader = LatestFrameReader(self._read, name=self.name)
            self._reader.start()
            self._reader.latest(wait=self.first_frame_timeout)
        except BaseException:
            self.close()
            raise

    def _configure(self, device: dict[str, Any]) -> None:
        self.calibration.check_image_size(*device["image_size"])
        if self.intrinsics_source == "device":
            params = dict(device)
        else:
            params = {
                "model": self.calibration.model,
                "intrinsics": self.calibration.intrinsics,
                "distortion": self.calibration.distortion,
                "image_size": self.calibration.image_size,
            }
            rel = np.abs(device["intrinsics"] - params["intrinsics"]).max() / device["intrinsics"][0, 0]
            if rel > 0.05:
                log.warning("camera %s: calibrated K differs from the factory K by %.1f %% of f", self.name, 100 * rel)
        self._params = params
        self._undistort = None
        if params["model"] == "pinhole" and np.any(params["distortion"]):
            self._undistort = Undistorter(
                CameraCalibration(
                    name=self.name, model="pinhole", image_size=params["image_size"], intrinsics=params["intrinsics"],
                    distortion=params["distortion"], extrinsics=np.eye(4), timestamp=self.calibration.timestamp,
                )
            )

    def _read(self) -> np.ndarray | None:
        try:
            frames = self.pipeline.wait_for_frames(self.timeout_ms)
        except RuntimeError:  # timeout: the stale-frame check handles a stalled camera
            return None
        color = frames.get_color_frame()
        if not color:
            return None
        rgb = np.asanyarray(color.get_data()).copy()
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise RuntimeError(f"camera {self.name!r}: expected RGB8 frames, got {rgb.dtype} {rgb.shape}")
        return self._undistort(rgb) if self._undistort is not None else rgb

    def grab(self) -> CameraFrame:
        if self._reader is None or self._params is None:
            raise RuntimeError(f"camera {self.name!r} is not connected: call connect() first")
        rgb, stamp, index = self._reader.latest()
        p = self._params
        return CameraFrame(
            rgb=rgb, timestamp=stamp, intrinsics=p["intrinsics"].copy(), extrinsics=self.extrinsics(),
            model=p["model"], distortion=p["distortion"][:4].copy() if p["model"] == "fisheye" else None, index=index,
        )

    def close(self) -> None:
        if self._reader is not None:
            self._reader.stop()
            self._reader = None
        if self.pipeline is not None:
            try:
                self.pipeline.stop()
            except RuntimeError:  # not started
                pass
            self.pipeline = None
        time.sleep(0)
