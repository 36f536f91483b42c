"""Image crops and resizes that keep the camera intrinsics right (numpy).

Shared by the training sampler (:class:`raven.data.SequenceDataset`) and the policy's
inference preprocessing, so that a frame is cropped the same way in both.

Pixel convention: pixel centres at integer coordinates (OpenCV), ``u`` = column, ``v`` = row.

- Cropping a window whose top-left pixel is (row ``top``, column ``left``) shifts the principal
  point: ``cx' = cx - left``, ``cy' = cy - top``; focal lengths and distortion are unchanged.
- Resizing from ``W`` to ``W'`` columns maps ``u' + 1/2 = (u + 1/2) W'/W`` (the pixel-area
  convention of ``cv2.resize``): ``fx' = fx W'/W``, ``cx' = (cx + 1/2) W'/W - 1/2``; likewise rows.
  Distortion coefficients act on normalised coordinates and are unchanged.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

__all__ = [
    "crop_intrinsics",
    "resize_intrinsics",
    "center_crop_offsets",
    "random_crop_offsets",
    "crop_image",
    "resize_image",
    "center_crop_observation",
    "resize_observation",
]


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


def _intrinsics(K: Any) -> np.ndarray:
    K = np.array(K, dtype=np.float64, copy=True)
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"K: expected shape (..., 3, 3), got {K.shape}")
    return K


def crop_intrinsics(K: Any, top: Any, left: Any) -> np.ndarray:
    """Intrinsics after cropping a window whose top-left pixel is (row ``top``, column ``left``).

    Args:
        K: ``[..., 3, 3]`` intrinsics.
        top, left: ints or arrays broadcasting with ``K[..., 0, 0]``.

    Returns:
        ``float64[..., 3, 3]``: ``cx - left``, ``cy - top``, everything else unchanged.
    """
    K = _intrinsics(K)
    K[..., 0, 2] -= np.asarray(left, dtype=np.float64)
    K[..., 1, 2] -= np.asarray(top, dtype=np.float64)
    return K


def resize_intrinsics(K: Any, in_size: Any, out_size: Any) -> np.ndarray:
    """Intrinsics after resizing an image from ``in_size = (H, W)`` to ``out_size = (H', W')``.

    Returns:
        ``float64[..., 3, 3]`` with ``fx, s`` scaled by ``W'/W``, ``fy`` by ``H'/H`` and
        ``c' = (c + 1/2) * scale - 1/2`` (integer pixel centres).
    """
    H, W = _size("in_size", in_size)
    h, w = _size("out_size", out_size)
    sx, sy = w / W, h / H
    K = _intrinsics(K)
    K[..., 0, 0] *= sx
    K[..., 0, 1] *= sx
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 1] *= sy
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K


def center_crop_offsets(in_size: Any, out_size: Any) -> tuple[int, int]:
    """``(top, left)`` of the centred ``out_size`` window in an ``in_size`` image (rounded down)."""
    H, W = _size("in_size", in_size)
    h, w = _size("out_size", out_size)
    if h > H or w > W:
        raise ValueError(f"out_size: crop {(h, w)} is larger than the image {(H, W)}")
    return (H - h) // 2, (W - w) // 2


def random_crop_offsets(in_size: Any, out_size: Any, rng: np.random.Generator | None = None) -> tuple[int, int]:
    """Uniformly random ``(top, left)`` of an ``out_size`` window inside an ``in_size`` image."""
    H, W = _size("in_size", in_size)
    h, w = _size("out_size", out_size)
    if h > H or w > W:
        raise ValueError(f"out_size: crop {(h, w)} is larger than the image {(H, W)}")
    rng = np.random.default_rng() if rng is None else rng
    return int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))


def crop_image(rgb: np.ndarray, top: int, left: int, size: Any) -> np.ndarray:
    """Crop ``rgb[..., H, W, C]`` to ``rgb[..., top:top+h, left:left+w, :]`` (a view)."""
    h, w = _size("size", size)
    rgb = np.asarray(rgb)
    if rgb.ndim < 3:
        raise ValueError(f"rgb: expected shape (..., H, W, C), got {rgb.shape}")
    H, W = rgb.shape[-3], rgb.shape[-2]
    if not (0 <= top and top + h <= H and 0 <= left and left + w <= W):
        raise ValueError(f"top/left: window ({top}, {left}) + {(h, w)} does not fit the image {(H, W)}")
    return rgb[..., top : top + h, left : left + w, :]


def resize_image(rgb: np.ndarray, size: Any) -> np.ndarray:
    """Resize ``uint8[..., H, W, 3]`` frames to ``size = (h, w)`` (area filter down, bilinear up; ``cv2``)."""
    import cv2

    h, w = _size("size", size)
    rgb = np.asarray(rgb)
    if rgb.ndim < 3:
        raise ValueError(f"rgb: expected shape (..., H, W, C), got {rgb.shape}")
    H, W = rgb.shape[-3], rgb.shape[-2]
    if (H, W) == (h, w):
        return rgb
    interp = cv2.INTER_AREA if (h <= H and w <= W) else cv2.INTER_LINEAR
    flat = rgb.reshape((-1,) + rgb.shape[-3:])
    out = np.stack([cv2.resize(np.ascontiguousarray(im), (w, h), interpolation=interp).reshape(h, w, rgb.shape[-1]) for im in flat])
    return out.reshape(rgb.shape[:-3] + (h, w, rgb.shape[-1]))


def _map_cameras(obs_step: Mapping[str, Any], fn) -> dict[str, Any]:
    if not isinstance(obs_step, Mapping) or "cameras" not in obs_step:
        raise ValueError("obs_step: expected an observation dict with a 'cameras' entry")
    out = dict(obs_step)
    out["cameras"] = {name: fn(name, dict(cam)) for name, cam in obs_step["cameras"].items()}
    return out


def center_crop_observation(obs_step: Mapping[str, Any], size: Any) -> dict[str, Any]:
    """Centre-crop every camera of a single-step observation dict and update its intrinsics.

    Args:
        obs_step: ``{"cameras": {name: {"rgb": uint8[H, W, 3], "intrinsics": [3, 3], ...}}, "robots": ...}``
            (the RAVEN data contract); any leading dims of ``rgb``/``intrinsics`` are kept.
        size: ``(h, w)`` or one int.

    Returns:
        A new dict (inputs untouched) with ``rgb`` of shape ``[..., h, w, 3]`` and the crop-adjusted intrinsics;
        extrinsics, model, distortion and robots are passed through.
    """
    size = _size("size", size)

    def fn(name: str, cam: dict[str, Any]) -> dict[str, Any]:
        rgb = np.asarray(cam["rgb"])
        top, left = center_crop_offsets(rgb.shape[-3:-1], size)
        cam["rgb"] = np.ascontiguousarray(crop_image(rgb, top, left, size))
        cam["intrinsics"] = crop_intrinsics(cam["intrinsics"], top, left)
        return cam

    return _map_cameras(obs_step, fn)


def resize_observation(obs_step: Mapping[str, Any], size: Any) -> dict[str, Any]:
    """Resize every camera of a single-step observation dict to ``size = (h, w)`` and update its intrinsics."""
    size = _size("size", size)

    def fn(name: str, cam: dict[str, Any]) -> dict[str, Any]:
        rgb = np.asarray(cam["rgb"])
        in_size = rgb.shape[-3:-1]
        cam["rgb"] = resize_image(rgb, size)
        cam["intrinsics"] = resize_intrinsics(cam["intrinsics"], in_size, size)
        return cam

    return _map_cameras(obs_step, fn)
