"""Camera-frame conventions: OpenGL/MuJoCo <-> OpenCV.

geotok's camera frame is OpenCV's: x right, y down, z forward (the optical axis). OpenGL and MuJoCo
cameras look down -z with y up and x right. The two frames differ by a rotation of pi about x,
``F = diag(1, -1, -1)``, so a camera-to-world pose converts by right-multiplication:

.. math::

   T_{cv} = T_{gl} \\, \\mathrm{diag}(1, -1, -1, 1), \\qquad T_{gl} = T_{cv} \\, \\mathrm{diag}(1, -1, -1, 1)

(``F`` is its own inverse, so both directions are the same operation). The camera centre is
unchanged; the camera's y and z axes flip.

.. note::

   robosuite's ``robosuite.utils.camera_utils.get_camera_extrinsic_matrix(sim, name)`` already
   returns the OpenCV camera-to-world matrix (it applies this right-multiplication itself): use it
   as is, don't convert it again. MuJoCo's raw ``data.cam_xmat``/``data.cam_xpos`` are OpenGL-style
   and need :func:`mujoco_to_opencv_pose`.
"""

from __future__ import annotations

from typing import TypeVar, Union

import torch
from torch import Tensor

from geotok.groups.se3 import SE3

__all__ = [
    "OPENGL_TO_OPENCV",
    "opengl_to_opencv_pose",
    "opencv_to_opengl_pose",
    "mujoco_to_opencv_pose",
    "opencv_to_mujoco_pose",
    "opengl_to_opencv_points",
]

#: ``diag(1, -1, -1)``: the rotation between the OpenGL and the OpenCV camera frames (its own inverse).
OPENGL_TO_OPENCV = (1.0, -1.0, -1.0)

PoseLike = TypeVar("PoseLike", bound=Union[SE3, Tensor])


def _flip(pose: PoseLike, name: str) -> PoseLike:
    if isinstance(pose, SE3):
        flip = torch.tensor(OPENGL_TO_OPENCV, dtype=pose.dtype, device=pose.device)
        return SE3.unchecked(pose.rotation * flip, pose.translation)  # R @ diag(f): scale columns
    if isinstance(pose, Tensor):
        if pose.ndim < 2 or pose.shape[-2:] != (4, 4):
            raise ValueError(f"{name}: expected an SE3 or a tensor of shape (..., 4, 4), got {tuple(pose.shape)}")
        if not pose.is_floating_point():
            raise TypeError(f"{name}: expected a floating-point tensor, got {pose.dtype}")
        flip = torch.tensor(OPENGL_TO_OPENCV + (1.0,), dtype=pose.dtype, device=pose.device)
        return pose * flip  # T @ diag(f, 1): scale columns
    raise TypeError(f"{name}: expected an SE3 or a torch.Tensor of shape (..., 4, 4), got {type(pose).__name__}")


def opengl_to_opencv_pose(pose: PoseLike) -> PoseLike:
    """Camera-to-world pose of an OpenGL-convention camera -> the OpenCV convention.

    Args:
        pose: an :class:`~geotok.groups.SE3` of any batch shape, or a tensor ``(..., 4, 4)``.

    Returns:
        The same type: ``pose @ diag(1, -1, -1, 1)``.
    """
    return _flip(pose, "pose")


def opencv_to_opengl_pose(pose: PoseLike) -> PoseLike:
    """Camera-to-world pose of an OpenCV-convention camera -> the OpenGL convention (the same operation)."""
    return _flip(pose, "pose")


#: MuJoCo cameras follow the OpenGL convention (look down -z, y up).
mujoco_to_opencv_pose = opengl_to_opencv_pose
opencv_to_mujoco_pose = opencv_to_opengl_pose


def opengl_to_opencv_points(points: Tensor) -> Tensor:
    """Camera-frame points ``(..., 3)`` of an OpenGL camera expressed in the OpenCV camera frame (``(x, -y, -z)``)."""
    if not isinstance(points, Tensor) or points.ndim < 1 or points.shape[-1] != 3:
        raise ValueError("points: expected a tensor of shape (..., 3)")
    return points * torch.tensor(OPENGL_TO_OPENCV, dtype=points.dtype, device=points.device)
