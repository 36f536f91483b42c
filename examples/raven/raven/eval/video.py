"""Rollout videos with the predicted end-effector trajectory drawn into the camera image.

The predicted absolute targets (world frame) are projected with the camera's own intrinsics and
camera-to-world extrinsics (geotok's camera model of that camera), so the overlay is also a visual
check of the camera parameters.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from geotok.cameras import camera_from_parameters
from geotok.groups import SE3

__all__ = ["project_targets", "draw_trajectory", "write_video"]


def project_targets(points: np.ndarray, camera: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(N, 3)`` -> pixels ``(N, 2)`` and a visibility mask ``(N,)`` in one observed camera.

    The camera of the observation dict (``intrinsics``, camera-to-world ``extrinsics``, ``model``,
    ``distortion`` and the size of ``rgb``) becomes a geotok camera model
    (:func:`geotok.cameras.camera_from_parameters`), which projects the points after the
    world-to-camera transform (float64). ``visible`` is the model's validity (in front of a
    pinhole, within a fisheye's field of view); pixels outside the image are left to the drawing.
    """
    height, width = np.asarray(camera["rgb"]).shape[:2]
    lens = camera_from_parameters(camera.get("model", "pinhole"), np.asarray(camera["intrinsics"], dtype=np.float64),
                                  camera.get("distortion"), width=width, height=height)
    world_to_camera = SE3.from_matrix(torch.as_tensor(np.asarray(camera["extrinsics"], dtype=np.float64))).inverse()
    x = torch.as_tensor(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    pixels, visible = lens.project(world_to_camera.transform_points(x))
    return pixels.numpy(), visible.numpy()


def draw_trajectory(image: np.ndarray, pixels: np.ndarray, visible: np.ndarray, scale: int = 1) -> np.ndarray:
    """Draw a polyline of dots (early steps green, late steps blue) on an upscaled copy of ``image (H, W, 3)``."""
    import cv2

    canvas = np.ascontiguousarray(np.repeat(np.repeat(image, scale, 0), scale, 1))
    n = len(pixels)
    points = [(int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5))) for u, v in pixels]
    for k in range(n):
        if not visible[k]:
            continue
        colour = (0, int(255 * (1 - k / max(n - 1, 1))), int(255 * k / max(n - 1, 1)))
        if k + 1 < n and visible[k + 1]:
            cv2.line(canvas, points[k], points[k + 1], colour, max(1, scale // 2))
        cv2.circle(canvas, points[k], max(1, scale), colour, -1)
    return canvas


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write RGB frames to ``.mp4`` (ffmpeg via imageio) or ``.gif``; written to a temp name, then renamed."""
    import os

    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if path.suffix == ".gif":
        imageio.mimsave(tmp, frames, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(tmp, frames, fps=fps, macro_block_size=1)
    os.replace(tmp, path)
    return path
