"""Crops and resizes of one observation step (numpy), the camera's intrinsics kept in step.

The policy's inference preprocessing crops a frame exactly like the training sampler
(:class:`raven.data.SequenceDataset`) does: both hand the image and its camera model to
:mod:`geotok.cameras.image_ops`, whose camera follows from
:meth:`~geotok.cameras.CameraModel.crop` and :meth:`~geotok.cameras.CameraModel.resize`
(pixel centres at integer coordinates: a crop shifts the principal point, a resize maps
``u' + 1/2 = (u + 1/2) W'/W``). This module only converts the numpy observation dict at the
boundary: ``uint8[..., H, W, 3]`` frames to torch ``(..., 3, H, W)`` and back, the intrinsics
to a camera model and back to ``float64[..., 3, 3]``.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
import torch

from geotok.cameras import CameraModel, camera_from_parameters
from geotok.cameras.image_ops import center_crop, resize_image

__all__ = ["center_crop_observation", "resize_observation"]


def _size(name: str, size: Any) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)):
        size = (int(size), int(size))
    try:
        h, w = (int(s) for s in size)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected (height, width) or one int, got {size!r}") from exc
    if h < 1 or w < 1:
        raise ValueError(f"{name}: expected positive (height, width), got {(h, w)}")
    return h, w


def _map_cameras(
    obs_step: Mapping[str, Any], fn: Callable[[torch.Tensor, CameraModel], tuple[torch.Tensor, CameraModel]]
) -> dict[str, Any]:
    """Apply ``fn(images (..., 3, H, W), camera) -> (images, camera)`` to every camera of ``obs_step``."""
    if not isinstance(obs_step, Mapping) or "cameras" not in obs_step:
        raise ValueError("obs_step: expected an observation dict with a 'cameras' entry, got "
                         f"{type(obs_step).__name__}")
    out = dict(obs_step)
    cameras = {}
    for name, cam in obs_step["cameras"].items():
        cam = dict(cam)
        rgb = np.asarray(cam["rgb"])
        if rgb.ndim < 3:
            raise ValueError(f"obs_step['cameras'][{name!r}]['rgb']: expected shape (..., H, W, 3), got {rgb.shape}")
        H, W = rgb.shape[-3:-1]
        # the stored parameters were checked where the observation entered; a crop may move the
        # principal point outside the image, so the derived camera is not validated either
        camera = camera_from_parameters(cam.get("model", "pinhole"), np.asarray(cam["intrinsics"], dtype=np.float64),
                                        cam.get("distortion"), width=W, height=H, validate=False)
        images, camera = fn(torch.from_numpy(np.ascontiguousarray(rgb)).movedim(-1, -3), camera)
        cam["rgb"] = np.ascontiguousarray(images.movedim(-3, -1).numpy())
        cam["intrinsics"] = camera.intrinsics.numpy()
        cameras[name] = cam
    out["cameras"] = cameras
    return out


def center_crop_observation(obs_step: Mapping[str, Any], size: Any) -> dict[str, Any]:
    """Centre-crop every camera of a single-step observation dict and update its intrinsics.

    The window's top-left pixel is ``((H - h) // 2, (W - w) // 2)``
    (:func:`geotok.cameras.image_ops.center_crop`), as in the sampler at evaluation.

    Args:
        obs_step: ``{"cameras": {name: {"rgb": uint8[H, W, 3], "intrinsics": [3, 3], ...}}, "robots": ...}``
            (the RAVEN data contract); any leading dims of ``rgb``/``intrinsics`` are kept.
        size: ``(h, w)`` or one int.

    Returns:
        A new dict (inputs untouched) with ``rgb`` of shape ``[..., h, w, 3]`` and the crop-adjusted
        ``float64`` intrinsics; extrinsics, model, distortion and robots are passed through.
    """
    h, w = _size("size", size)
    return _map_cameras(obs_step, lambda images, camera: center_crop(images, camera, h, w))


def resize_observation(obs_step: Mapping[str, Any], size: Any) -> dict[str, Any]:
    """Resize every camera of a single-step observation dict to ``size = (h, w)`` and update its intrinsics.

    Frames are resampled by :func:`geotok.cameras.image_ops.resize_image` (bilinear, antialiased
    when shrinking), as in the sampler.

    Returns:
        A new dict (inputs untouched) with ``rgb`` of shape ``[..., h, w, 3]`` and the resized
        ``float64`` intrinsics; everything else passed through.
    """
    h, w = _size("size", size)
    return _map_cameras(obs_step, lambda images, camera: resize_image(images, camera, h, w))
