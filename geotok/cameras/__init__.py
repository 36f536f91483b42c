"""Camera models (pinhole, Kannala-Brandt fisheye, equidistant) and camera-frame conventions.

All models share the interface of :class:`~geotok.cameras.base.CameraModel`: ``project``,
``unproject``, ``unproject_jacobian``, ``crop``, ``resize``, ``flip``, in the OpenCV camera frame
(x right, y down, z forward) with pixel centres at integer coordinates.
"""

from __future__ import annotations

from typing import Any

from geotok.cameras.base import CameraModel, as_float_tensor
from geotok.cameras.conventions import (
    OPENGL_TO_OPENCV,
    mujoco_to_opencv_pose,
    opencv_to_mujoco_pose,
    opencv_to_opengl_pose,
    opengl_to_opencv_pose,
)
from geotok.cameras.fisheye import EquidistantCamera, FisheyeCamera
from geotok.cameras.pinhole import PinholeCamera, intrinsics_matrix

__all__ = [
    "CameraModel",
    "PinholeCamera",
    "FisheyeCamera",
    "EquidistantCamera",
    "CAMERA_MODELS",
    "camera_from_parameters",
    "intrinsics_matrix",
    "OPENGL_TO_OPENCV",
    "opengl_to_opencv_pose",
    "opencv_to_opengl_pose",
    "mujoco_to_opencv_pose",
    "opencv_to_mujoco_pose",
]

#: model name -> camera class
CAMERA_MODELS: dict[str, type[CameraModel]] = {
    "pinhole": PinholeCamera,
    "fisheye": FisheyeCamera,
    "equidistant": EquidistantCamera,
}


def camera_from_parameters(
    model: str,
    intrinsics: Any,
    distortion: Any,
    width: int,
    height: int,
    **kwargs: Any,
) -> CameraModel:
    """Build a camera from stored parameters (the RAVEN data contract's ``model``, ``intrinsics``, ``distortion``).

    Args:
        model: ``"pinhole"``, ``"fisheye"`` (Kannala-Brandt) or ``"equidistant"``.
        intrinsics: ``K``, shape ``(..., 3, 3)`` (tensor or array).
        distortion: ``(..., 4)`` coefficients ``(k1, k2, k3, k4)`` for ``"fisheye"``; for ``"pinhole"`` and
            ``"equidistant"`` it must be ``None`` or all zeros.
        width: image width in pixels.
        height: image height in pixels.
        **kwargs: passed to the camera class (e.g. ``validate``, ``max_incidence``).

    Raises:
        ValueError: for an unknown model name, or non-zero distortion for a model without one.
    """
    if not isinstance(model, str) or model not in CAMERA_MODELS:
        raise ValueError(f"model: expected one of {sorted(CAMERA_MODELS)}, got {model!r}")
    K = as_float_tensor(intrinsics, "intrinsics")
    if model == "fisheye":
        if distortion is None:
            raise ValueError("distortion is required for model 'fisheye' (shape (..., 4): k1, k2, k3, k4)")
        return FisheyeCamera(K, as_float_tensor(distortion, "distortion", dtype=K.dtype),
                             width=width, height=height, **kwargs)
    if distortion is not None:
        k = as_float_tensor(distortion, "distortion")
        if k.numel() and bool((k != 0).any()):
            raise ValueError(
                f"distortion: expected None or zeros for model {model!r} (it has no distortion coefficients); "
                "use model 'fisheye' for Kannala-Brandt distortion"
            )
    return CAMERA_MODELS[model](K, width=width, height=height, **kwargs)
