"""The OpenCV calibration procedures: intrinsics from board images, board poses, hand-eye, and undistortion.

They produce the entries of the calibration file (:mod:`raven.real.calibration`) and apply them:

- :func:`calibrate_intrinsics` (checkerboard, pinhole or fisheye) and :func:`calibrate_intrinsics_charuco` (ChArUco
  boards, if ``cv2.aruco`` is available) give an :class:`IntrinsicsResult`, which becomes a
  :class:`~raven.real.calibration.CameraCalibration` with :meth:`IntrinsicsResult.to_camera_calibration`;
- :func:`board_pose` (board-to-camera from one image);
- :func:`calibrate_hand_eye` (wrist camera, ``cv2.calibrateHandEye``), :func:`calibrate_eye_to_hand` (fixed camera,
  board held by the gripper) and :func:`fixed_camera_extrinsics` (fixed camera from a board at a known place);
- :class:`Undistorter` remaps a distorted pinhole image to the distortion-free one with the same ``K``.

All are tested on synthetic images of known cameras. Conventions are the file's: OpenCV camera frames, pixel centres
at integer coordinates, transforms frame-to-parent in metres. ``cv2`` is imported when a procedure runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .calibration import CALIBRATION_MODELS, CalibrationError, CameraCalibration, check_transform, now_timestamp

__all__ = [
    "IntrinsicsResult",
    "Undistorter",
    "board_pose",
    "calibrate_eye_to_hand",
    "calibrate_hand_eye",
    "calibrate_intrinsics",
    "calibrate_intrinsics_charuco",
    "checkerboard_points",
    "detect_charuco",
    "detect_checkerboard",
    "fixed_camera_extrinsics",
    "make_charuco_board",
]


class Undistorter:
    """Remaps a distorted pinhole image to the distortion-free pinhole image with the same ``K``.

    Args:
        calibration: a pinhole :class:`CameraCalibration`.
    """

    def __init__(self, calibration: CameraCalibration) -> None:
        import cv2

        if calibration.model != "pinhole":
            raise CalibrationError(f"Undistorter: camera {calibration.name!r} is {calibration.model}, not pinhole")
        self.calibration = calibration
        w, h = calibration.image_size
        self._maps = cv2.initUndistortRectifyMap(
            calibration.intrinsics, calibration.distortion, None, calibration.intrinsics, (w, h), cv2.CV_32FC1
        )

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        h, w = rgb.shape[:2]
        self.calibration.check_image_size(w, h)
        return cv2.remap(rgb, self._maps[0], self._maps[1], interpolation=cv2.INTER_LINEAR)


# --------------------------------------------------------------------------------------------------------------
# intrinsics, board poses, hand-eye
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntrinsicsResult:
    """Result of an intrinsics calibration.

    Attributes:
        model: ``"pinhole"`` or ``"fisheye"``.
        intrinsics: float64 (3, 3).
        distortion: float64 ``(5,)`` (pinhole k1, k2, p1, p2, k3) or ``(4,)`` (fisheye k1..k4).
        rms_px: RMS reprojection error in pixels.
        image_size: ``(width, height)``.
        board_to_camera: float64 ``(N, 4, 4)`` pose of the board in each used image.
        used: indices of the input images the board was found in.
    """

    model: str
    intrinsics: np.ndarray
    distortion: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    board_to_camera: np.ndarray
    used: tuple[int, ...]

    def to_camera_calibration(
        self,
        name: str,
        *,
        extrinsics: Any = None,
        hand_eye: Any = None,
        robot: str = "robot0",
        timestamp: str | None = None,
    ) -> CameraCalibration:
        """A :class:`CameraCalibration` entry from this result plus the camera's extrinsics or hand-eye transform."""
        return CameraCalibration(
            name=name,
            model=self.model,
            image_size=self.image_size,
            intrinsics=self.intrinsics,
            distortion=self.distortion,
            extrinsics=extrinsics,
            hand_eye=hand_eye,
            robot=robot,
            timestamp=timestamp or now_timestamp(),
            reprojection_error_px=float(self.rms_px),
        )


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"images: expected uint8 images, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return img
    raise ValueError(f"images: expected (H, W) or (H, W, 3) images, got shape {img.shape}")


def _pattern(pattern_size: Any) -> tuple[int, int]:
    if (
        not isinstance(pattern_size, (tuple, list))
        or len(pattern_size) != 2
        or not all(isinstance(v, int) and v >= 2 for v in pattern_size)
    ):
        raise ValueError(f"pattern_size: expected (columns, rows) of inner corners, each >= 2, got {pattern_size!r}")
    return int(pattern_size[0]), int(pattern_size[1])


def checkerboard_points(pattern_size: tuple[int, int], square_size: float) -> np.ndarray:
    """Inner-corner positions of a checkerboard in its own frame (z = 0), in OpenCV's detection order.

    Args:
        pattern_size: ``(columns, rows)`` of inner corners.
        square_size: side of one square, metres.

    Returns:
        float64 ``(columns * rows, 3)``; corner ``i`` is at ``(i % columns, i // columns, 0) * square_size``.
    """
    cols, rows = _pattern(pattern_size)
    if not (isinstance(square_size, (int, float)) and square_size > 0):
        raise ValueError(f"square_size: expected a positive number of metres, got {square_size!r}")
    grid = np.zeros((rows * cols, 3), np.float64)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * float(square_size)
    return grid


def detect_checkerboard(image: np.ndarray, pattern_size: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners of a checkerboard, float64 ``(columns * rows, 2)``, or ``None`` when not found."""
    import cv2

    gray = _gray(image)
    cols, rows = _pattern(pattern_size)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(gray, corners.astype(np.float32), (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


def _rt_to_matrix(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    import cv2

    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]
    m[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return m


def _check_model(model: str) -> None:
    if model not in CALIBRATION_MODELS:
        raise ValueError(f"model: expected one of {list(CALIBRATION_MODELS)}, got {model!r}")


def _check_images(images: Sequence[np.ndarray], model: str) -> tuple[int, int]:
    """Checks the arguments every intrinsics calibration takes; returns the images' common ``(width, height)``."""
    _check_model(model)
    if len(images) == 0:
        raise ValueError("images: expected a non-empty sequence of images, got an empty one")
    sizes = {(int(np.shape(im)[1]), int(np.shape(im)[0])) for im in images}
    if len(sizes) != 1:
        raise CalibrationError(f"images: expected images of one size, got {sorted(sizes)}")
    return sizes.pop()


def _calibrate(
    object_points: list[np.ndarray], image_points: list[np.ndarray], image_size: tuple[int, int], model: str
) -> tuple[float, np.ndarray, np.ndarray, list[np.ndarray]]:
    import cv2

    if model == "pinhole":
        rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
            [o.astype(np.float32) for o in object_points],
            [i.astype(np.float32).reshape(-1, 1, 2) for i in image_points],
            image_size,
            None,
            None,
        )
        dist = np.asarray(dist, dtype=np.float64).reshape(-1)[:5]
    elif model == "fisheye":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
        rms, k, dist, rvecs, tvecs = cv2.fisheye.calibrate(
            [o.reshape(1, -1, 3).astype(np.float64) for o in object_points],
            [i.reshape(1, -1, 2).astype(np.float64) for i in image_points],
            image_size,
            np.zeros((3, 3)),
            np.zeros(4),
            flags=flags,
            criteria=criteria,
        )
        dist = np.asarray(dist, dtype=np.float64).reshape(-1)
    else:
        _check_model(model)
    poses = [_rt_to_matrix(r, t) for r, t in zip(rvecs, tvecs)]
    return float(rms), np.asarray(k, dtype=np.float64), dist, poses


def calibrate_intrinsics(
    images: Sequence[np.ndarray],
    pattern_size: tuple[int, int],
    square_size: float,
    *,
    model: str = "pinhole",
    min_views: int = 4,
) -> IntrinsicsResult:
    """Intrinsics and distortion from images of a checkerboard (``cv2.calibrateCamera`` / ``cv2.fisheye.calibrate``).

    Args:
        images: uint8 ``(H, W, 3)`` RGB or ``(H, W)`` images of one camera, the board in varied poses (tilted,
            near the image borders).
        pattern_size: ``(columns, rows)`` of inner corners.
        square_size: metres.
        model: ``"pinhole"`` or ``"fisheye"``.
        min_views: the fewest images with a detected board to accept.

    Raises:
        CalibrationError: too few boards were found, or the images differ in size.
    """
    image_size = _check_images(images, model)
    obj = checkerboard_points(pattern_size, square_size)
    object_points, image_points, used = [], [], []
    for i, im in enumerate(images):
        corners = detect_checkerboard(im, pattern_size)
        if corners is not None:
            object_points.append(obj)
            image_points.append(corners)
            used.append(i)
    if len(used) < min_views:
        raise CalibrationError(
            f"images: the {pattern_size} checkerboard was found in {len(used)} of {len(images)} images; at least "
            f"{min_views} are needed"
        )
    rms, k, dist, poses = _calibrate(object_points, image_points, image_size, model)
    return IntrinsicsResult(model, k, dist, rms, image_size, np.stack(poses), tuple(used))


def make_charuco_board(
    squares: tuple[int, int] = (7, 5),
    square_length: float = 0.04,
    marker_length: float = 0.03,
    dictionary: str = "DICT_5X5_100",
) -> Any:
    """A ``cv2.aruco.CharucoBoard`` (needs OpenCV >= 4.7 with the aruco module).

    Args:
        squares: ``(columns, rows)`` of squares.
        square_length: metres.
        marker_length: metres, smaller than ``square_length``.
        dictionary: name of a predefined ArUco dictionary in ``cv2.aruco``.
    """
    import cv2

    if not hasattr(cv2, "aruco") or not hasattr(cv2.aruco, "CharucoBoard"):
        raise RuntimeError("ChArUco boards need OpenCV >= 4.7 with the aruco module (opencv-contrib or opencv>=4.7)")
    if not 0 < marker_length < square_length:
        raise ValueError(f"marker_length: expected a length in (0, square_length={square_length}), got {marker_length}")
    if not hasattr(cv2.aruco, dictionary):
        raise ValueError(f"dictionary: expected the name of a predefined cv2.aruco dictionary, got {dictionary!r}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    return cv2.aruco.CharucoBoard(tuple(squares), float(square_length), float(marker_length), d)


def detect_charuco(image: np.ndarray, board: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """ChArUco corners of ``board`` in ``image``: ``(object_points (N, 3), image_points (N, 2))`` or ``None``."""
    import cv2

    gray = _gray(image)
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < 6:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    return np.asarray(obj, np.float64).reshape(-1, 3), np.asarray(img, np.float64).reshape(-1, 2)


def calibrate_intrinsics_charuco(
    images: Sequence[np.ndarray], board: Any, *, model: str = "pinhole", min_views: int = 4
) -> IntrinsicsResult:
    """Like :func:`calibrate_intrinsics`, from images of a ChArUco board (partly visible boards still count)."""
    image_size = _check_images(images, model)
    object_points, image_points, used = [], [], []
    for i, im in enumerate(images):
        found = detect_charuco(im, board)
        if found is not None:
            object_points.append(found[0])
            image_points.append(found[1])
            used.append(i)
    if len(used) < min_views:
        raise CalibrationError(
            f"images: the ChArUco board was found in {len(used)} of {len(images)} images; at least {min_views} "
            "are needed"
        )
    rms, k, dist, poses = _calibrate(object_points, image_points, image_size, model)
    return IntrinsicsResult(model, k, dist, rms, image_size, np.stack(poses), tuple(used))


def board_pose(
    object_points: np.ndarray,
    image_points: np.ndarray,
    intrinsics: np.ndarray,
    distortion: np.ndarray | None = None,
    *,
    model: str = "pinhole",
) -> np.ndarray:
    """Board-to-camera (4, 4) from detected corners (``cv2.solvePnP``; fisheye points are undistorted first).

    Args:
        object_points: float ``(N, 3)`` corners in the board frame (e.g. :func:`checkerboard_points`).
        image_points: float ``(N, 2)`` detected pixels.
        intrinsics: (3, 3).
        distortion: pinhole OpenCV coefficients, or fisheye ``k1..k4``.
        model: ``"pinhole"`` or ``"fisheye"``.
    """
    import cv2

    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    img = np.asarray(image_points, np.float64).reshape(-1, 2)
    if obj.shape[0] != img.shape[0] or obj.shape[0] < 4:
        raise ValueError(
            f"object_points, image_points: expected N >= 4 matching points, got {obj.shape} and {img.shape}"
        )
    k = np.asarray(intrinsics, np.float64)
    dist = np.zeros(0) if distortion is None else np.asarray(distortion, np.float64).reshape(-1)
    if model == "fisheye":
        norm = cv2.fisheye.undistortPoints(img.reshape(-1, 1, 2), k, dist.reshape(4)).reshape(-1, 2)
        ok, rvec, tvec = cv2.solvePnP(obj, norm, np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    elif model == "pinhole":
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist if dist.size else None, flags=cv2.SOLVEPNP_ITERATIVE)
    else:
        _check_model(model)
    if not ok:
        raise CalibrationError("board_pose: cv2.solvePnP did not converge")
    return _rt_to_matrix(rvec, tvec)


_HAND_EYE_METHODS = {"tsai": "CALIB_HAND_EYE_TSAI", "park": "CALIB_HAND_EYE_PARK", "horaud": "CALIB_HAND_EYE_HORAUD",
                     "andreff": "CALIB_HAND_EYE_ANDREFF", "daniilidis": "CALIB_HAND_EYE_DANIILIDIS"}


def _transforms(values: Sequence[Any], name: str) -> list[np.ndarray]:
    out = []
    for i, v in enumerate(values):
        if hasattr(v, "as_matrix") and not isinstance(v, np.ndarray):
            v = v.as_matrix().detach().cpu().double().numpy()
        out.append(check_transform(v, f"{name}[{i}]"))
    return out


def _capture_pairs(tcp_to_base: Sequence[Any], target_to_camera: Sequence[Any]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The hand-eye captures as checked (4, 4) arrays, the same number (at least 3) of each."""
    a = _transforms(tcp_to_base, "tcp_to_base")
    b = _transforms(target_to_camera, "target_to_camera")
    if len(a) != len(b) or len(a) < 3:
        raise ValueError(
            f"tcp_to_base, target_to_camera: expected the same number (>= 3) of captures, got {len(a)} and {len(b)}"
        )
    return a, b


def _hand_eye(a_list: list[np.ndarray], b_list: list[np.ndarray], method: str) -> np.ndarray:
    import cv2

    if method not in _HAND_EYE_METHODS:
        raise ValueError(f"method: expected one of {sorted(_HAND_EYE_METHODS)}, got {method!r}")
    r, t = cv2.calibrateHandEye(
        [a[:3, :3] for a in a_list],
        [a[:3, 3].reshape(3, 1) for a in a_list],
        [b[:3, :3] for b in b_list],
        [b[:3, 3].reshape(3, 1) for b in b_list],
        method=getattr(cv2, _HAND_EYE_METHODS[method]),
    )
    x = np.eye(4)
    x[:3, :3] = np.asarray(r, np.float64)
    x[:3, 3] = np.asarray(t, np.float64).reshape(3)
    # re-orthonormalise (the solvers return rotations good to ~1e-12, but make it exact for the file)
    u, _, vt = np.linalg.svd(x[:3, :3])
    x[:3, :3] = u @ vt
    return x


def calibrate_hand_eye(
    tcp_to_base: Sequence[Any], target_to_camera: Sequence[Any], *, method: str = "park"
) -> np.ndarray:
    """Camera-to-TCP (4, 4) of a wrist camera (``cv2.calibrateHandEye``, eye-in-hand).

    Hold a board fixed in the world, move the arm to >= 3 (better 10-20) poses with large rotations between them,
    and record at each the TCP pose (``getActualTCPPose``) and the board pose in the camera (:func:`board_pose`).

    Args:
        tcp_to_base: (4, 4) arrays or :class:`~geotok.groups.SE3`, the TCP pose at each capture.
        target_to_camera: (4, 4) board-to-camera at each capture.
        method: ``"tsai"``, ``"park"``, ``"horaud"``, ``"andreff"`` or ``"daniilidis"``.
    """
    a, b = _capture_pairs(tcp_to_base, target_to_camera)
    return _hand_eye(a, b, method)


def calibrate_eye_to_hand(
    tcp_to_base: Sequence[Any], target_to_camera: Sequence[Any], *, method: str = "park"
) -> np.ndarray:
    """Camera-to-base (4, 4) of a fixed camera, from a board held by the gripper (eye-to-hand).

    The same solver with the TCP poses inverted: with the board rigidly on the TCP and the camera fixed,
    ``base_to_tcp`` plays the role of ``tcp_to_base``. Compose the result with the base-to-world transform to get
    the camera's extrinsics.
    """
    a, b = _capture_pairs(tcp_to_base, target_to_camera)
    return _hand_eye([np.linalg.inv(m) for m in a], b, method)


def fixed_camera_extrinsics(board_to_camera: Any, board_to_world: Any) -> np.ndarray:
    """Camera-to-world (4, 4) of a fixed camera that sees a board at a known place in the world.

    ``camera_to_world = board_to_world @ inverse(board_to_camera)``. ``board_to_world`` comes e.g. from touching
    three board corners with the TCP.
    """
    b2c = check_transform(board_to_camera, "board_to_camera")
    b2w = check_transform(board_to_world, "board_to_world")
    return b2w @ np.linalg.inv(b2c)
