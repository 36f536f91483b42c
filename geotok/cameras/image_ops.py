"""Image operations that keep a camera model in step with the pixels.

Each function takes images and the camera that took them and returns the new images with the new
camera (built by :meth:`~geotok.cameras.base.CameraModel.crop`, ``resize`` or ``flip``), so
that a 3D point keeps projecting onto the same image content. Images are torch tensors laid out
``(..., C, H, W)`` (rows top to bottom, the OpenCV orientation).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from geotok.cameras.base import CameraModel

__all__ = ["crop_image", "center_crop", "random_crop", "resize_image", "flip_image"]


def _check_images(images: Any, camera: CameraModel) -> Tensor:
    if not isinstance(images, Tensor):
        raise TypeError(f"images: expected a torch.Tensor of shape (..., C, H, W), got {type(images).__name__}")
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera: expected a geotok camera model, got {type(camera).__name__}")
    if images.ndim < 3:
        raise ValueError(f"images must have shape (..., C, H, W), got {tuple(images.shape)}")
    if tuple(images.shape[-2:]) != (camera.height, camera.width):
        raise ValueError(
            f"images have size (H, W) = {tuple(images.shape[-2:])} but the camera's image is "
            f"({camera.height}, {camera.width})"
        )
    return images


def crop_image(images: Tensor, camera: CameraModel, top: int, left: int, height: int, width: int) -> tuple[Tensor, CameraModel]:
    """``images[..., top:top + height, left:left + width]`` and the matching camera (the same crop for all images)."""
    images = _check_images(images, camera)
    new_camera = camera.crop(top, left, height, width)  # validates the window
    return images[..., top : top + height, left : left + width], new_camera


def center_crop(images: Tensor, camera: CameraModel, height: int, width: int) -> tuple[Tensor, CameraModel]:
    """Crop the centre ``height x width`` window (offsets ``(H - height) // 2``, ``(W - width) // 2``)."""
    images = _check_images(images, camera)
    if height > camera.height or width > camera.width:
        raise ValueError(f"crop size ({height}, {width}) exceeds the image size ({camera.height}, {camera.width})")
    return crop_image(images, camera, (camera.height - height) // 2, (camera.width - width) // 2, height, width)


def random_crop(
    images: Tensor,
    camera: CameraModel,
    height: int,
    width: int,
    *,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, CameraModel, Tensor]:
    """A different random crop per sample of a batch, with per-sample intrinsics.

    The window of sample ``b`` is drawn uniformly (``top`` first, then ``left``, each with one
    ``torch.randint`` over the batch) and shared by all images of that sample, for instance the
    ``T`` steps of an observation history laid out ``(B, T, C, H, W)``.

    Args:
        images: ``(B, *S, C, H, W)``: ``B`` samples of ``*S`` images each.
        camera: batch shape broadcastable with ``(B,)``: ``()``, ``(1,)`` or ``(B,)``; or
            ``(B, *S')`` with two or more dimensions, one camera per image (e.g. per history step
            of each sample: ``(B, T)``), whose offsets are those of their sample; or, for ``B = 1``,
            any batch shape.
        height: crop height.
        width: crop width.
        generator: random generator (CPU) for reproducible crops.

    Returns:
        ``(crops (B, *S, C, height, width), camera, offsets (B, 2) = (top, left))``; the camera's
        batch shape is that of ``camera.crop`` with ``(B,)`` offsets.
    """
    images = _check_images(images, camera)
    if images.ndim < 4:
        raise ValueError(f"images: expected shape (B, ..., C, H, W), got {tuple(images.shape)}")
    B = images.shape[0]
    if height > camera.height or width > camera.width:
        raise ValueError(f"crop size ({height}, {width}) exceeds the image size ({camera.height}, {camera.width})")
    top = torch.randint(0, camera.height - height + 1, (B,), generator=generator)
    left = torch.randint(0, camera.width - width + 1, (B,), generator=generator)
    batch = tuple(camera.batch_shape)
    # offsets on the camera's leading (sample) dimension; a camera of another batch shape broadcasts with (B,)
    lead = (B,) + (1,) * (len(batch) - 1) if len(batch) >= 2 and batch[0] == B else (B,)
    new_camera = camera.crop(top.reshape(lead), left.reshape(lead), height, width)
    # one slice per sample (B small views and one copy): several times faster than a gather
    windows = [images[b, ..., t : t + height, l : l + width] for b, (t, l) in enumerate(zip(top.tolist(), left.tolist()))]
    crops = torch.stack(windows)
    return crops.contiguous(), new_camera, torch.stack([top, left], dim=-1)


def resize_image(
    images: Tensor,
    camera: CameraModel,
    new_height: int,
    new_width: int,
    *,
    mode: str = "bilinear",
    antialias: bool = True,
) -> tuple[Tensor, CameraModel]:
    """Resize with ``torch.nn.functional.interpolate(..., align_corners=False)``, whose sampling
    (``u' = (u + 0.5) s - 0.5``) is the one :meth:`~geotok.cameras.base.CameraModel.resize` assumes.

    Integer images are resized in float32 and rounded back to their dtype.
    """
    images = _check_images(images, camera)
    new_camera = camera.resize(new_height, new_width)
    lead = images.shape[:-3]
    x = images.reshape((-1,) + images.shape[-3:])
    dtype = x.dtype
    if not x.is_floating_point():
        x = x.to(torch.float32)
    kwargs: dict[str, Any] = {}
    if mode in ("bilinear", "bicubic"):
        kwargs = {"align_corners": False, "antialias": antialias}
    elif mode != "nearest-exact" and mode != "area":
        raise ValueError(f"mode: expected 'bilinear', 'bicubic', 'area' or 'nearest-exact' (consistent with the "
                         f"pixel-centre convention), got {mode!r}")
    y = F.interpolate(x, size=(new_height, new_width), mode=mode, **kwargs)
    if not dtype.is_floating_point:
        info = torch.iinfo(dtype)
        y = y.round().clamp(info.min, info.max).to(dtype)
    return y.reshape(lead + y.shape[-3:]), new_camera


def flip_image(
    images: Tensor, camera: CameraModel, horizontal: bool = True, vertical: bool = False
) -> tuple[Tensor, CameraModel, Any]:
    """Flip images and camera; see :meth:`~geotok.cameras.base.CameraModel.flip`.

    Returns:
        ``(images, camera, flip_transform)``: compose the new extrinsics as ``extrinsics @ flip_transform``.
    """
    images = _check_images(images, camera)
    new_camera, transform = camera.flip(horizontal, vertical)
    dims = ([-1] if horizontal else []) + ([-2] if vertical else [])
    return (torch.flip(images, dims=dims) if dims else images), new_camera, transform
