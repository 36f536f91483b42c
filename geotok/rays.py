"""Ray frames: one SE(3) pose per feature-map cell.

A feature map of ``H' x W'`` cells computed from an image assigns each cell a pixel, its *cell
centre* (:func:`cell_centers`, which accounts for stride, padding and kernel size through
:func:`conv_geometry`; a crop is accounted for by cropping the camera,
:meth:`~geotok.cameras.base.CameraModel.crop`). :func:`ray_frames` turns each cell centre
``(u, v)`` into a pose ``(R, t)``, camera-to-world:

1. ``z = d(u, v)``, the unit ray through the cell centre (:meth:`~geotok.cameras.base.CameraModel.unproject`);
2. ``w = d d / d u``, the exact derivative of the unprojection with respect to ``u``
   (:meth:`~geotok.cameras.base.CameraModel.unproject_jacobian`: closed form for every model), the
   image-plane direction in which ``u`` increases at that cell;
3. ``x = normalize(w - (w . z) z)`` (Gram-Schmidt against ``z``);
4. ``y = z x x`` (cross product), so ``(x, y, z)`` is right-handed; ``y`` points along increasing
   ``v`` up to the skew and the distortion's shear (exactly for a pinhole without skew at the
   principal point);
5. in the camera frame the pose is ``(R_cam = [x | y | z], 0)``: its origin is the camera centre;
   with the camera-to-world ``extrinsics`` ``M`` the pose is ``M @ (R_cam, 0)``, i.e. rotation
   ``R_M R_cam`` and translation ``t_M``.

At the principal point of a pinhole without skew, ``R_cam`` is the identity: the frame is the camera
frame. Because the frames depend on the camera only through ``M``, a global transform ``g`` of the
scene (``M -> g M``) maps every frame to ``g`` times it: the basis of the SE(3) equivariance of
:class:`~geotok.tokenizers.RayTokenizer`.

Mirrored cameras (one negative focal length, from a single-axis
:meth:`~geotok.cameras.base.CameraModel.flip`) are rejected: their frames would be left-handed.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor, nn

from geotok.cameras.base import CameraModel
from geotok.groups.se3 import SE3
from geotok.groups.validation import values_checked

__all__ = ["cell_centers", "conv_geometry", "ray_frames", "as_extrinsics"]

Pair = tuple[float, float]


def _pair(value: Any, name: str) -> Pair:
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"{name}: expected a number or a pair (along rows/v, along columns/u), got {value!r}")
        a, b = value
    else:
        a = b = value
    try:
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a number or a pair of numbers, got {value!r}") from None
    return a, b


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive int, got {value!r}")
    return value


def conv_geometry(layers: Sequence[Any]) -> tuple[Pair, Pair]:
    """Stride and offset of a stack of convolutions/poolings: cell ``j`` is centred at ``offset + stride * j``.

    One layer with kernel ``k``, stride ``s``, padding ``p`` and dilation ``r`` centres its output cell
    ``j`` on input coordinate ``s j + r (k - 1) / 2 - p``. Stacked layers compose:
    ``stride = s_1 s_2 ...`` and ``offset = o_1 + s_1 o_2 + s_1 s_2 o_3 + ...``. The result is in pixel
    coordinates of the network's input, with pixel centres at integer coordinates.

    For ResNet-18's trunk (7x7 conv stride 2 padding 3, 3x3 max pool stride 2 padding 1, then three
    stride-2 stages of 3x3 convs with padding 1) this gives stride 32 and offset 0: cell ``j`` is
    centred on pixel ``32 j``, *not* on ``32 j + 15.5`` as an even tiling of the image would suggest.

    Args:
        layers: ``nn.Conv2d``, ``nn.MaxPool2d``, ``nn.AvgPool2d`` modules (``nn.Sequential`` is walked,
            other modules without spatial effect, e.g. norms and activations, are skipped) or tuples
            ``(kernel, stride, padding)`` / ``(kernel, stride, padding, dilation)`` (each an int or a
            ``(rows, columns)`` pair), in the order they are applied.

    Returns:
        ``(stride, offset)``, each a pair ``(along rows/v, along columns/u)``, to pass to :func:`cell_centers`.
    """
    stride = [1.0, 1.0]
    offset = [0.0, 0.0]
    for spec in _flatten_layers(layers):
        k, s, p, r = (_pair(x, n) for x, n in zip(spec, ("kernel", "stride", "padding", "dilation")))
        for a in range(2):
            o = r[a] * (k[a] - 1) / 2 - p[a]
            offset[a] += stride[a] * o
            stride[a] *= s[a]
    return (stride[0], stride[1]), (offset[0], offset[1])


def _flatten_layers(layers: Sequence[Any]) -> list[tuple[Any, Any, Any, Any]]:
    out: list[tuple[Any, Any, Any, Any]] = []
    for layer in layers:
        if isinstance(layer, nn.Sequential):
            out.extend(_flatten_layers(list(layer)))
        elif isinstance(layer, (nn.Conv2d, nn.MaxPool2d)):
            if isinstance(layer.padding, str):
                raise ValueError(f"conv_geometry needs numeric padding, got padding={layer.padding!r} in {layer}")
            out.append((layer.kernel_size, layer.stride, layer.padding, layer.dilation))
        elif isinstance(layer, nn.AvgPool2d):
            out.append((layer.kernel_size, layer.stride, layer.padding, 1))
        elif isinstance(layer, nn.Module):
            continue
        elif isinstance(layer, (tuple, list)) and len(layer) in (3, 4):
            out.append(tuple(layer) + ((1,) if len(layer) == 3 else ()))  # type: ignore[arg-type]
        else:
            raise TypeError(f"layers must hold conv/pool modules or (kernel, stride, padding[, dilation]) tuples, got {layer!r}")
    return out


def cell_centers(
    image_height: int,
    image_width: int,
    feature_height: int,
    feature_width: int,
    stride: Any = None,
    offset: Any = None,
    *,
    dtype: torch.dtype | None = None,
    device: Any = None,
) -> Tensor:
    """Pixel coordinates of the centres of the cells of a feature map.

    * Default (no ``stride``/``offset``): the cells tile the image evenly, cell ``j`` covers
      ``W / W'`` pixels and its centre is ``u_j = (j + 0.5) W / W' - 0.5`` (pixel centres at integer
      coordinates), likewise ``v_i = (i + 0.5) H / H' - 0.5``.
    * With ``stride``/``offset`` (numbers or ``(rows, columns)`` pairs, e.g. from :func:`conv_geometry`):
      ``u_j = offset_u + stride_u j`` and ``v_i = offset_v + stride_v i``. A missing ``stride`` is
      ``H / H'`` (``W / W'``); a missing ``offset`` is ``(stride - 1) / 2``, the centre of the first
      ``stride`` pixels.

    Args:
        image_height: height ``H`` of the image the feature map was computed from.
        image_width: width ``W`` of that image.
        feature_height: number of rows ``H'`` of the feature map.
        feature_width: number of columns ``W'`` of the feature map.
        stride: pixels between neighbouring cells.
        offset: pixel coordinate of cell 0.
        dtype: floating dtype of the result (default: torch's default dtype).
        device: device of the result.

    Returns:
        ``(H', W', 2)``: ``[..., 0] = u`` (column coordinate), ``[..., 1] = v`` (row coordinate).
    """
    H, W = _positive_int(image_height, "image_height"), _positive_int(image_width, "image_width")
    Hf, Wf = _positive_int(feature_height, "feature_height"), _positive_int(feature_width, "feature_width")
    dtype = dtype or torch.get_default_dtype()
    if stride is None and offset is None:
        sv, su = H / Hf, W / Wf
        ov, ou = 0.5 * sv - 0.5, 0.5 * su - 0.5
    else:
        sv, su = _pair(stride, "stride") if stride is not None else (H / Hf, W / Wf)
        if sv <= 0 or su <= 0:
            raise ValueError(f"stride: expected a positive number, got {stride!r}")
        ov, ou = _pair(offset, "offset") if offset is not None else (0.5 * sv - 0.5, 0.5 * su - 0.5)
    v = ov + sv * torch.arange(Hf, dtype=dtype, device=device)
    u = ou + su * torch.arange(Wf, dtype=dtype, device=device)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu, vv], dim=-1)


def as_extrinsics(extrinsics: Any, name: str = "extrinsics", *, validate: bool = True) -> SE3:
    """Validate camera-to-world extrinsics given as an :class:`~geotok.groups.SE3` or a ``(..., 4, 4)`` tensor.

    Args:
        extrinsics: the poses.
        name: the argument name in error messages.
        validate: check the values (finite; for a matrix, rigid). ``False`` trusts an ``SE3`` that was
            validated where the data entered and reads no tensor value (no host-device
            synchronisation); a matrix is then converted unchecked. Types and shapes are always checked.

    Raises:
        ValueError: wrong shape, NaN/inf, or a matrix that is not a rigid transform.
        TypeError: neither an ``SE3`` nor a tensor.
    """
    if isinstance(extrinsics, SE3):
        pose = extrinsics
    elif isinstance(extrinsics, Tensor):
        if extrinsics.ndim < 2 or extrinsics.shape[-2:] != (4, 4):
            raise ValueError(f"{name}: expected an SE3 or a tensor of shape (..., 4, 4), got {tuple(extrinsics.shape)}")
        if validate and values_checked() and not bool(torch.isfinite(extrinsics.detach()).all()):
            raise ValueError(f"{name}: expected finite values, got NaN or infinite values")
        try:
            pose = SE3.from_matrix(extrinsics, validate=validate)
        except ValueError as exc:
            raise ValueError(f"{name} is not a rigid camera-to-world transform: {exc}") from None
    else:
        raise TypeError(f"{name}: expected an SE3 or a torch.Tensor of shape (..., 4, 4), got {type(extrinsics).__name__}")
    if validate and values_checked() and not (
        bool(torch.isfinite(pose.rotation.detach()).all()) and bool(torch.isfinite(pose.translation.detach()).all())
    ):
        raise ValueError(f"{name}: expected finite values, got NaN or infinite values")
    return pose


def ray_frames(
    camera: CameraModel,
    extrinsics: Any = None,
    pixels: Tensor | None = None,
    *,
    feature_size: tuple[int, int] | None = None,
    stride: Any = None,
    offset: Any = None,
    return_valid: bool = False,
    validate: bool = True,
) -> SE3 | tuple[SE3, Tensor]:
    """One SE(3) pose per feature-map cell (construction in :mod:`geotok.rays`).

    Args:
        camera: a camera model, batch shape ``C``.
        extrinsics: camera-to-world pose(s) in the OpenCV convention, an ``SE3`` or ``(..., 4, 4)``
            tensor of batch shape ``E`` broadcastable with ``C``; ``None`` gives frames in the camera frame.
        pixels: cell centres, ``(H', W', 2)`` shared by the batch or ``(*batch, H', W', 2)`` with
            ``batch = broadcast(C, E)``. Give either ``pixels`` or ``feature_size``.
        feature_size: ``(H', W')``: use :func:`cell_centers` of the camera's image with ``stride``/``offset``.
        stride: see :func:`cell_centers`.
        offset: see :func:`cell_centers`.
        return_valid: also return the validity mask (``False`` for cells outside a fisheye's domain,
            whose frames are finite placeholders on the domain's border).
        validate: check the values of ``camera`` (not mirrored) and ``extrinsics`` (see
            :func:`as_extrinsics`). ``False`` is the trusted path for inputs validated where the data
            entered: it reads no tensor value, so it performs no host-device synchronisation.

    Returns:
        ``SE3`` of shape ``(*batch, H' * W')`` (dtype: the promoted dtype of camera and extrinsics) in row-major cell order (``i * W' + j``, the order of
        ``feature_map.flatten(-2)``), and with ``return_valid`` a boolean tensor of the same shape.

    Raises:
        ValueError: mirrored camera, non-finite or non-rigid extrinsics, batch shapes that do not
            broadcast, bad pixel shapes, or both/neither of ``pixels`` and ``feature_size``.
        TypeError: ``camera`` is not a camera model, ``extrinsics`` neither an ``SE3`` nor a tensor,
            ``pixels`` not a floating-point tensor.
    """
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera: expected a geotok camera model, got {type(camera).__name__}")
    if validate and values_checked() and bool(camera.is_mirrored.any()):
        raise ValueError(
            "camera is mirrored (fx * fy < 0, e.g. from a single-axis flip): its ray frames would be left-handed; "
            "flip both axes (a 180 degree roll, exact) or don't flip"
        )
    pose = None if extrinsics is None else as_extrinsics(extrinsics, validate=validate)
    ext_shape = torch.Size() if pose is None else pose.shape
    try:
        batch = torch.broadcast_shapes(camera.batch_shape, ext_shape)
    except RuntimeError:
        raise ValueError(
            f"extrinsics batch shape {tuple(ext_shape)} does not broadcast with the camera's batch shape "
            f"{tuple(camera.batch_shape)}"
        ) from None
    if (pixels is None) == (feature_size is None):
        raise ValueError("pass exactly one of pixels (cell centres) and feature_size (H', W')")
    if pixels is None:
        assert feature_size is not None
        if len(feature_size) != 2:
            raise ValueError(f"feature_size: expected (H', W'), got {feature_size!r}")
        pixels = cell_centers(camera.height, camera.width, feature_size[0], feature_size[1], stride, offset,
                              dtype=camera.dtype, device=camera.device)
    elif not isinstance(pixels, Tensor) or not pixels.is_floating_point():
        raise TypeError("pixels: expected a floating-point tensor of shape (H', W', 2) or (*batch, H', W', 2)")
    if pixels.ndim == 3:
        pixels = pixels.reshape((1,) * len(batch) + pixels.shape)
    if pixels.ndim != 3 + len(batch) or pixels.shape[-1] != 2:
        raise ValueError(
            f"pixels must have shape (H', W', 2) or (*batch, H', W', 2) with batch {tuple(batch)}, got {tuple(pixels.shape)}"
        )
    cam = camera.expand(batch) if camera.batch_shape != batch else camera
    if pose is not None and pose.dtype != cam.dtype:  # compute in the promoted dtype of camera and extrinsics
        dtype = torch.promote_types(cam.dtype, pose.dtype)
        cam = cam.to(dtype)
        pose = SE3.unchecked(pose.rotation.to(dtype), pose.translation.to(dtype))
    pixels = pixels.to(cam.dtype)
    d, jac, valid = cam.unproject_jacobian(pixels)
    w = jac[..., 0]
    x = w - (w * d).sum(-1, keepdim=True) * d
    x = x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny ** 0.5)
    y = torch.linalg.cross(d, x, dim=-1)
    R = torch.stack([x, y, d], dim=-1)  # columns: the frame's axes in the camera frame
    R = R.flatten(-4, -3)
    valid = valid.expand(d.shape[:-1]).flatten(-2)
    if pose is None:
        frames = SE3.unchecked(R, torch.zeros(R.shape[:-1], dtype=R.dtype, device=R.device))
    else:
        rot = pose.rotation.unsqueeze(-3)
        frames = SE3.unchecked(rot @ R, pose.translation.unsqueeze(-2).expand(R.shape[:-1]))
    return (frames, valid) if return_valid else frames
