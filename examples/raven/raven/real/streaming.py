"""A background reader that keeps only the newest frame of a camera.

Cameras deliver frames at their own rate (30 Hz) and drivers buffer them; the control loop runs at 5 Hz and must
see the *newest* frame, never one that waited in a queue. :class:`LatestFrameReader` reads in a thread and keeps
the last frame with the host time it arrived; when the device stalls the timestamp stops advancing and the control
loop's stale-frame check (:meth:`raven.real.safety.SafetyFilter.check_frames`) stops the arm.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import numpy as np

__all__ = ["LatestFrameReader"]

log = logging.getLogger(__name__)


class LatestFrameReader:
    """Calls ``read()`` in a loop in a daemon thread and keeps the newest result.

    Args:
        read: returns an RGB uint8 ``(H, W, 3)`` frame, or ``None`` when no frame is available (end of a video
            file, a timeout); may raise, which ends the thread (the error is re-raised by :meth:`latest`).
        name: thread name (for logs).
        idle_sleep: seconds to wait after a ``None``.
    """

    def __init__(self, read: Callable[[], np.ndarray | None], name: str = "camera", idle_sleep: float = 0.005) -> None:
        self._read = read
        self._name = name
        self._idle = idle_sleep
        self._lock = threading.Lock()
        self._frame: np.ndarray | None = None
        self._stamp = float("nan")
        self._index = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name=f"{self._name}-reader", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                frame = self._read()
                if frame is None:
                    time.sleep(self._idle)
                    continue
                stamp = time.monotonic()
                with self._lock:
                    self._frame, self._stamp = frame, stamp
                    self._index += 1
        except BaseException as exc:
            log.error("camera %s reader stopped: %s", self._name, exc)
            self._error = exc

    def latest(self, wait: float = 0.0) -> tuple[np.ndarray, float, int]:
        """``(rgb, host timestamp, frame index)`` of the newest frame.

        Args:
            wait: seconds to wait for a first frame.

        Raises:
            RuntimeError: no frame arrived yet, or the reader failed.
        """
        deadline = time.monotonic() + wait
        while True:
            with self._lock:
                frame, stamp, index = self._frame, self._stamp, self._index
            if self._error is not None:
                raise RuntimeError(f"camera {self._name!r} failed: {self._error}") from self._error
            if frame is not None:
                return frame, stamp, index
            if time.monotonic() >= deadline:
                raise RuntimeError(f"camera {self._name!r} has delivered no frame yet")
            time.sleep(0.005)
