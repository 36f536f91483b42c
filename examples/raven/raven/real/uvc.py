"""Generic camera backend on OpenCV's ``VideoCapture``: any UVC webcam or capture card, e.g. a GoPro over HDMI.

A GoPro's wide lens is a fisheye: calibrate it with ``model="fisheye"``
(:func:`raven.real.calibrate.calibrate_intrinsics`) and the frames go to the policy unchanged with their
Kannala-Brandt ``k1..k4``, modelled by :class:`geotok.cameras.FisheyeCamera` (built and validated at connect time).
A pinhole camera with lens distortion is undistorted to a distortion-free pinhole image with the same ``K``.

Capture cards often ignore the requested resolution: the size actually delivered is checked against the
calibration, and a mismatch fails at connect time, before anything moves.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from .calibrate import Undistorter
from .calibration import CalibrationError, CameraCalibration
from .protocols import CameraFrame, ExtrinsicsSource, _ContextManager
from .streaming import LatestFrameReader

__all__ = ["UVCCamera"]

log = logging.getLogger(__name__)


class UVCCamera(_ContextManager):
    """An OpenCV ``VideoCapture`` device as a :class:`~raven.real.protocols.Camera`.

    Args:
        name: camera name in observations.
        calibration: this camera's :class:`~raven.real.calibration.CameraCalibration`.
        extrinsics: camera-to-world source.
        device: a device index (``0`` for ``/dev/video0``), a device path, or a video file / stream URL.
        fps: requested frame rate.
        fourcc: requested pixel format (``"MJPG"`` gives full frame rates over USB 2), or ``None``.
        first_frame_timeout: seconds :meth:`connect` waits for the first frame.
    """

    def __init__(
        self,
        name: str,
        calibration: CameraCalibration,
        extrinsics: ExtrinsicsSource,
        *,
        device: int | str = 0,
        fps: float = 30.0,
        fourcc: str | None = "MJPG",
        first_frame_timeout: float = 5.0,
    ) -> None:
        if isinstance(device, bool) or not isinstance(device, (int, str)):
            raise TypeError(f"device must be an index or a path/URL, got {type(device).__name__}")
        if fourcc is not None and (not isinstance(fourcc, str) or len(fourcc) != 4):
            raise ValueError(f"fourcc must be a 4-character code such as 'MJPG', got {fourcc!r}")
        self.name, self.calibration, self.extrinsics = name, calibration, extrinsics
        self.device, self.fps, self.fourcc = device, float(fps), fourcc
        self.first_frame_timeout = float(first_frame_timeout)
        self.capture: Any = None
        self.camera_model: Any = None
        self._undistort = Undistorter(calibration) if calibration.needs_undistortion else None
        self._reader: LatestFrameReader | None = None

    def connect(self) -> None:
        if self.capture is not None:
            return
        import cv2

        self.camera_model = self.calibration.camera_model()  # validates the lens model (e.g. fisheye monotonicity)
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            raise ConnectionError(f"cannot open camera {self.name!r} (device {self.device!r}) with OpenCV")
        width, height = self.calibration.image_size
        if self.fourcc is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        ok, first = cap.read()
        if not ok or first is None:
            cap.release()
            raise ConnectionError(f"camera {self.name!r} (device {self.device!r}) opened but delivers no frames")
        try:
            self.calibration.check_image_size(first.shape[1], first.shape[0])
        except CalibrationError:
            cap.release()
            raise
        self.capture = cap
        self._reader = LatestFrameReader(self._read, name=self.name)
        self._reader.start()
        try:
            self._reader.latest(wait=self.first_frame_timeout)
        except BaseException:
            self.close()
            raise

    def _read(self) -> np.ndarray | None:
        import cv2

        ok, bgr = self.capture.read()
        if not ok or bgr is None:
            return None
        if bgr.ndim != 3 or bgr.shape[2] != 3:
            raise RuntimeError(f"camera {self.name!r}: expected colour frames, got shape {bgr.shape}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return self._undistort(rgb) if self._undistort is not None else rgb

    def grab(self) -> CameraFrame:
        if self._reader is None:
            raise RuntimeError(f"camera {self.name!r} is not connected: call connect() first")
        rgb, stamp, index = self._reader.latest()
        cal = self.calibration
        return CameraFrame(
            rgb=rgb, timestamp=stamp, intrinsics=cal.intrinsics.copy(), extrinsics=self.extrinsics(), model=cal.model,
            distortion=cal.obs_distortion, index=index,
        )

    def close(self) -> None:
        if self._reader is not None:
            self._reader.stop()
            self._reader = None
        if self.capture is not None:
            self.capture.release()
            self.capture = None
