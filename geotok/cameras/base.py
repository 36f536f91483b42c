"""Shared machinery of the camera models: intrinsics, batching, validation and image operations.

Every camera model maps between points in the **OpenCV camera frame** (x right, y down, z forward
along the optical axis) and **pixels** ``(u, v)`` (``u`` = column, ``v`` = row) with pixel centres
at integer coordinates: pixel (row ``i``, column ``j``) is the point ``(u, v) = (j, i)`` and an
image of ``width`` x ``height`` pixels spans ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``.

A model is split in two steps:

1. a *lens* step between a direction (or point) in the camera frame and *normalized image
   coordinates* ``m = (m_x, m_y)``, specific to the model (``m = (X/Z, Y/Z)`` for a pinhole,
   ``m = theta_d (X, Y) / r`` for a fisheye), and
2. the affine *intrinsics* step shared by all models,
   ``u = f_x m_x + s m_y + c_x``, ``v = f_y m_y + c_y``, i.e. ``[u, v, 1]^T = K [m_x, m_y, 1]^T`` with

   .. math::

      K = \\begin{pmatrix} f_x & s & c_x \\\\ 0 & f_y & c_y \\\\ 0 & 0 & 1 \\end{pmatrix}.

Crop, resize and flip change only ``K`` (and the image size), which is why they live here.

**Batching.** The intrinsics (and the distortion of a fisheye) may carry a batch shape ``(...)``
so that every sample has its own camera. Inputs of :meth:`CameraModel.project` and
:meth:`CameraModel.unproject` are laid out ``(*batch_shape, *S, D)``: their *leading* dimensions
are matched with the camera's batch shape (each either equal or 1), and any number of further
dimensions ``S`` (points or pixels per camera) follows. A camera without batch dimensions accepts
any ``(*S, D)``.
"""

from __future__ import annotations

from typing import Any, ClassVar, Sequence

import torch
from torch import Tensor

from geotok.groups.validation import values_checked

__all__ = ["CameraModel", "as_float_tensor"]


def as_float_tensor(value: Any, name: str, *, dtype: torch.dtype | None = None, device: Any = None) -> Tensor:
    """Convert ``value`` (tensor, array, sequence or number) to a floating-point tensor.

    Tensors that already are floating point keep their dtype (and autograd graph) unless ``dtype``
    is given; integer inputs become ``torch.get_default_dtype()``.

    Raises:
        TypeError: if ``value`` cannot be converted to a numeric tensor (the message names ``name``).
    """
    if isinstance(value, Tensor):
        t = value
    else:
        try:
            t = torch.as_tensor(value)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(f"{name}: expected a tensor or array of numbers, got {type(value).__name__}") from exc
    if t.dtype == torch.bool or t.is_complex():
        raise TypeError(f"{name}: expected a real-valued tensor, got dtype {t.dtype}")
    if dtype is not None:
        t = t.to(dtype=dtype)
    elif not t.is_floating_point():
        t = t.to(dtype=torch.get_default_dtype())
    if device is not None:
        t = t.to(device=device)
    return t


def _check_int(value: Any, name: str, *, minimum: int = 1) -> int:
    import numbers

    if isinstance(value, Tensor) and value.ndim == 0 and not value.is_floating_point() and value.dtype != torch.bool:
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name}: expected an int, got {type(value).__name__}")
    value = int(value)
    if value < minimum:
        raise ValueError(f"{name}: expected a value >= {minimum}, got {value}")
    return value


def _check_finite(t: Tensor, name: str) -> None:
    if values_checked() and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name}: expected finite values, got NaN or infinite values")


class CameraModel:
    """Base class of the camera models (:class:`~geotok.cameras.PinholeCamera`,
    :class:`~geotok.cameras.FisheyeCamera`, :class:`~geotok.cameras.EquidistantCamera`).

    Subclasses implement the lens step (:meth:`_direction_to_normalized`,
    :meth:`_normalized_to_direction`) and :meth:`_replace`; everything else is shared.

    Args:
        intrinsics: ``K``, shape ``(..., 3, 3)``, upper triangular with last row ``(0, 0, 1)``.
        width: image width in pixels.
        height: image height in pixels.
        validate: check the parameters (finite, non-singular, positive focal lengths, principal
            point inside the image). Derived cameras (crop, resize, flip) skip the checks: a crop
            may legitimately move the principal point out of the image.
        allow_negative_focal: accept negative focal lengths, which describe mirrored images (see
            :meth:`flip`); zero focal lengths are always rejected.
    """

    model: ClassVar[str] = ""

    def __init__(
        self,
        intrinsics: Tensor,
        *,
        width: int,
        height: int,
        validate: bool = True,
        allow_negative_focal: bool = False,
    ) -> None:
        K = as_float_tensor(intrinsics, "intrinsics")
        if K.ndim < 2 or K.shape[-2:] != (3, 3):
            raise ValueError(f"intrinsics must have shape (..., 3, 3), got {tuple(K.shape)}")
        self._K = K
        self.width = _check_int(width, "width")
        self.height = _check_int(height, "height")
        if validate and values_checked():  # value checks are skipped while torch.compile traces
            self._validate_intrinsics(allow_negative_focal)

    # ------------------------------------------------------------------ validation
    def _validate_intrinsics(self, allow_negative_focal: bool) -> None:
        K = self._K.detach()
        _check_finite(K, "intrinsics")
        zero = torch.zeros((), dtype=K.dtype, device=K.device)
        tol = 1e-6 * (1.0 + K.abs().amax())
        structural = torch.stack(
            [K[..., 1, 0], K[..., 2, 0], K[..., 2, 1], K[..., 2, 2] - 1.0], dim=-1
        )
        if not bool((structural.abs() <= tol).all()):
            raise ValueError(
                "intrinsics: expected upper triangular [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                "(K[1, 0] = K[2, 0] = K[2, 1] = 0 and K[2, 2] = 1)"
            )
        fx, fy = K[..., 0, 0], K[..., 1, 1]
        if bool(((fx == zero) | (fy == zero)).any()):
            raise ValueError("intrinsics is singular: the focal lengths fx = K[0, 0] and fy = K[1, 1] must be non-zero")
        if not allow_negative_focal and bool(((fx < 0) | (fy < 0)).any()):
            raise ValueError(
                "intrinsics must have positive focal lengths fx = K[0, 0] > 0 and fy = K[1, 1] > 0; "
                "negative values describe mirrored images (pass allow_negative_focal=True if that is meant)"
            )
        cx, cy = K[..., 0, 2], K[..., 1, 2]
        if bool(((cx < -0.5) | (cx > self.width - 0.5)).any()) or bool(((cy < -0.5) | (cy > self.height - 0.5)).any()):
            raise ValueError(
                f"intrinsics does not match the image size (width={self.width}, height={self.height}): the principal "
                f"point (cx, cy) must lie inside [-0.5, width - 0.5] x [-0.5, height - 0.5], got cx in "
                f"[{float(cx.min()):.3f}, {float(cx.max()):.3f}], cy in [{float(cy.min()):.3f}, {float(cy.max()):.3f}] "
                "(are the intrinsics for another resolution?)"
            )

    # ------------------------------------------------------------------ parameters
    @property
    def intrinsics(self) -> Tensor:
        """The intrinsic matrix ``K``, shape ``(*batch_shape, 3, 3)``."""
        return self._K

    K = intrinsics

    @property
    def fx(self) -> Tensor:
        """Focal length along ``u`` in pixels, shape ``batch_shape``."""
        return self._K[..., 0, 0]

    @property
    def fy(self) -> Tensor:
        """Focal length along ``v`` in pixels, shape ``batch_shape``."""
        return self._K[..., 1, 1]

    @property
    def cx(self) -> Tensor:
        """Principal point ``u`` coordinate, shape ``batch_shape``."""
        return self._K[..., 0, 2]

    @property
    def cy(self) -> Tensor:
        """Principal point ``v`` coordinate, shape ``batch_shape``."""
        return self._K[..., 1, 2]

    @property
    def skew(self) -> Tensor:
        """Skew ``s = K[0, 1]`` in pixels, shape ``batch_shape`` (OpenCV's fisheye ``alpha`` is ``s / fx``)."""
        return self._K[..., 0, 1]

    @property
    def distortion(self) -> Tensor:
        """Distortion coefficients ``(k1, k2, k3, k4)``, shape ``(*batch_shape, 4)`` (zeros for a pinhole)."""
        return torch.zeros(self.batch_shape + (4,), dtype=self.dtype, device=self.device)

    @property
    def batch_shape(self) -> torch.Size:
        """Batch shape of the camera parameters."""
        return self._K.shape[:-2]

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the parameters."""
        return self._K.dtype

    @property
    def device(self) -> torch.device:
        """Device of the parameters."""
        return self._K.device

    @property
    def image_size(self) -> tuple[int, int]:
        """``(height, width)``, the order of torch image tensors."""
        return (self.height, self.width)

    @property
    def is_mirrored(self) -> Tensor:
        """``fx * fy < 0``, shape ``batch_shape``: the camera sees a mirror image (a single-axis flip)."""
        return (self.fx * self.fy) < 0

    # ------------------------------------------------------------------ subclass hooks
    def _direction_to_normalized(self, points: Tensor, params: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Lens step forward: camera-frame points ``(..., 3)`` -> normalized coordinates ``(..., 2)`` and validity."""
        raise NotImplementedError

    def _normalized_to_direction(
        self, m: Tensor, params: dict[str, Tensor], *, jacobian: bool
    ) -> tuple[Tensor, Tensor | None, Tensor]:
        """Lens step backward: normalized coordinates ``(..., 2)`` -> unit directions ``(..., 3)``, optionally
        the Jacobian ``d direction / d m`` ``(..., 3, 2)``, and validity ``(...)``."""
        raise NotImplementedError

    def _lens_parameters(self) -> dict[str, Tensor]:
        """Model parameters with shape ``(*batch_shape, k)`` or ``batch_shape`` (broadcast by :meth:`_aligned`)."""
        return {}

    def _replace(self, intrinsics: Tensor, width: int, height: int, allow_negative_focal: bool = False) -> "CameraModel":
        """A camera of the same model and lens with new intrinsics (same batch shape) and image size.

        Not validated: used by crop, resize and flip, whose inputs were validated.
        """
        if intrinsics.shape != self._K.shape:
            raise ValueError(f"intrinsics must keep the shape {tuple(self._K.shape)}, got {tuple(intrinsics.shape)}")
        new = self._map(lambda p, trailing: p)
        new._K = intrinsics
        new.width = width
        new.height = height
        return new

    # ------------------------------------------------------------------ batching
    def _aligned(self, x: Tensor, name: str, last: int) -> tuple[Tensor, dict[str, Tensor], int]:
        """Check ``x`` (``(*batch, *S, last)``) and return it with the parameters reshaped to broadcast.

        Returns ``(x, params, n_extra)`` where every parameter of shape ``(*batch, *rest)`` becomes
        ``(*batch, 1, ..., 1, *rest)`` with ``n_extra = len(S)`` ones; intrinsics are under ``"K"``.
        """
        if not isinstance(x, Tensor):
            x = as_float_tensor(x, name, dtype=self.dtype, device=self.device)
        elif not x.is_floating_point():
            x = x.to(self.dtype)
        if x.ndim < 1 or x.shape[-1] != last:
            raise ValueError(f"{name} must have shape (..., {last}), got {tuple(x.shape)}")
        batch = self.batch_shape
        nb = len(batch)
        if x.ndim - 1 < nb:
            raise ValueError(
                f"{name} must have shape (*batch_shape, ..., {last}) with the camera's batch_shape {tuple(batch)} "
                f"leading, got {tuple(x.shape)}"
            )
        lead = x.shape[:nb]
        for a, b in zip(lead, batch):
            if a != b and a != 1 and b != 1:
                raise ValueError(
                    f"{name} has leading dimensions {tuple(lead)} that do not broadcast with the camera's batch_shape "
                    f"{tuple(batch)} (shape (*batch_shape, ..., {last}) expected, got {tuple(x.shape)})"
                )
        n_extra = x.ndim - 1 - nb
        params = {"K": self._K, **self._lens_parameters()}
        out = {}
        for key, p in params.items():
            rest = p.shape[nb:]
            out[key] = p.reshape(batch + (1,) * n_extra + rest)
        return x, out, n_extra

    # ------------------------------------------------------------------ projection
    def project(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """Project camera-frame points to pixels.

        Args:
            points: ``(*batch_shape, ..., 3)`` points in the OpenCV camera frame.

        Returns:
            ``(pixels, valid)``: pixels ``(*batch, ..., 2)`` as ``(u, v)`` and a boolean mask ``(*batch, ...)``,
            ``True`` where the model can image the point (in front of a pinhole; incidence at most
            ``max_incidence`` for a fisheye). Invalid entries hold finite placeholder values. Whether a
            pixel falls inside the image is a separate question: :meth:`in_image`.
        """
        points, params, _ = self._aligned(points, "points", 3)
        m, valid = self._direction_to_normalized(points, params)
        return self._normalized_to_pixels(m, params["K"]), valid

    def unproject(self, pixels: Tensor) -> tuple[Tensor, Tensor]:
        """Unit ray directions through pixels.

        Args:
            pixels: ``(*batch_shape, ..., 2)`` pixel coordinates ``(u, v)``.

        Returns:
            ``(directions, valid)``: unit vectors ``(*batch, ..., 3)`` in the OpenCV camera frame and a
            boolean mask ``(*batch, ...)``, ``False`` for pixels outside the model's valid domain
            (their directions are finite placeholders on the domain's border).
        """
        pixels, params, _ = self._aligned(pixels, "pixels", 2)
        m = self._pixels_to_normalized(pixels, params["K"])
        d, _, valid = self._normalized_to_direction(m, params, jacobian=False)
        return d, valid

    def unproject_jacobian(self, pixels: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Unit ray directions and their exact derivatives with respect to the pixel coordinates.

        The derivative is analytic (no finite differences, no autograd), so it is exact, batched and
        itself differentiable.

        Args:
            pixels: ``(*batch_shape, ..., 2)`` pixel coordinates ``(u, v)``.

        Returns:
            ``(directions, jacobian, valid)``: directions ``(*batch, ..., 3)``, ``jacobian``
            ``(*batch, ..., 3, 2)`` whose columns are ``d direction / du`` and ``d direction / dv``,
            and the validity mask ``(*batch, ...)``.
        """
        pixels, params, _ = self._aligned(pixels, "pixels", 2)
        K = params["K"]
        m = self._pixels_to_normalized(pixels, K)
        d, jac_m, valid = self._normalized_to_direction(m, params, jacobian=True)
        assert jac_m is not None
        # m = K^-1 [u, v, 1]: dm_x/du = 1/fx, dm_y/du = 0, dm_x/dv = -s/(fx fy), dm_y/dv = 1/fy
        fx, fy, s = K[..., 0, 0], K[..., 1, 1], K[..., 0, 1]
        d_du = jac_m[..., 0] / fx.unsqueeze(-1)
        d_dv = jac_m[..., 1] / fy.unsqueeze(-1) - jac_m[..., 0] * (s / (fx * fy)).unsqueeze(-1)
        return d, torch.stack([d_du, d_dv], dim=-1), valid

    @staticmethod
    def _normalized_to_pixels(m: Tensor, K: Tensor) -> Tensor:
        mx, my = m[..., 0], m[..., 1]
        u = K[..., 0, 0] * mx + K[..., 0, 1] * my + K[..., 0, 2]
        v = K[..., 1, 1] * my + K[..., 1, 2]
        return torch.stack([u, v], dim=-1)

    @staticmethod
    def _pixels_to_normalized(pixels: Tensor, K: Tensor) -> Tensor:
        u, v = pixels[..., 0], pixels[..., 1]
        my = (v - K[..., 1, 2]) / K[..., 1, 1]
        mx = (u - K[..., 0, 2] - K[..., 0, 1] * my) / K[..., 0, 0]
        return torch.stack([mx, my], dim=-1)

    def in_image(self, pixels: Tensor) -> Tensor:
        """``True`` where ``pixels`` ``(..., 2)`` lie inside ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``."""
        u, v = pixels[..., 0], pixels[..., 1]
        return (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (v <= self.height - 0.5)

    # ------------------------------------------------------------------ image operations
    def crop(self, top: int | Tensor, left: int | Tensor, height: int, width: int) -> "CameraModel":
        """The camera of the crop ``image[..., top:top + height, left:left + width]``.

        A crop translates pixel coordinates: ``u' = u - left``, ``v' = v - top``, so
        ``cx' = cx - left`` and ``cy' = cy - top``; focal lengths, skew and distortion are unchanged.

        Args:
            top: first row of the crop, an int or an integer tensor broadcastable to ``batch_shape``
                (a different random crop per sample).
            left: first column of the crop, like ``top``.
            height: crop height in pixels.
            width: crop width in pixels.

        Raises:
            ValueError: if the crop does not fit inside the image.
        """
        height = _check_int(height, "height")
        width = _check_int(width, "width")
        top_t = self._offset(top, "top", self.height - height)
        left_t = self._offset(left, "left", self.width - width)
        shift = torch.zeros(torch.broadcast_shapes(self.batch_shape, top_t.shape, left_t.shape) + (3, 3),
                            dtype=self.dtype, device=self.device)
        shift[..., 0, 2] = left_t
        shift[..., 1, 2] = top_t
        return self._broadcast_replace(self._K - shift, width, height)

    def _offset(self, value: int | Tensor, name: str, maximum: int) -> Tensor:
        if maximum < 0:
            raise ValueError(f"the crop is larger than the image ({self.width}x{self.height})")
        if isinstance(value, Tensor):
            if value.is_floating_point():
                if not bool((value == value.round()).all()):
                    raise ValueError(f"{name} must hold integers, got non-integer values")
            t = value.to(device=self.device)
        else:
            t = torch.as_tensor(_check_int(value, name, minimum=0), device=self.device)
        if bool((t < 0).any()) or bool((t > maximum).any()):
            raise ValueError(f"{name} must lie in [0, {maximum}] so that the crop fits inside the image, got {t.tolist()}")
        try:
            torch.broadcast_shapes(t.shape, self.batch_shape)
        except RuntimeError:
            raise ValueError(f"{name} of shape {tuple(t.shape)} does not broadcast with batch_shape {tuple(self.batch_shape)}") from None
        return t.to(self.dtype)

    def resize(self, new_height: int, new_width: int) -> "CameraModel":
        """The camera of the image resized to ``new_height`` x ``new_width``.

        With pixel centres at integer coordinates, resizing by ``s = new_width / width`` maps
        ``u' = (u + 0.5) s - 0.5`` (and likewise ``v``), which is what
        ``torch.nn.functional.interpolate(..., align_corners=False)``, OpenCV's ``cv2.resize`` and
        PIL do. Hence ``fx' = s fx``, ``skew' = s skew``, ``cx' = (cx + 0.5) s - 0.5``, and the same
        for ``fy, cy`` with ``new_height / height``. The lens (distortion) is unchanged.
        """
        new_height = _check_int(new_height, "new_height")
        new_width = _check_int(new_width, "new_width")
        sx = new_width / self.width
        sy = new_height / self.height
        # entry by entry rather than as a matrix product: the formulas above to the last bit
        K = self._K.clone()
        K[..., 0, :2] = self._K[..., 0, :2] * sx
        K[..., 0, 2] = (self._K[..., 0, 2] + 0.5) * sx - 0.5
        K[..., 1, 1] = self._K[..., 1, 1] * sy
        K[..., 1, 2] = (self._K[..., 1, 2] + 0.5) * sy - 0.5
        return self._replace(K, new_width, new_height, allow_negative_focal=True)

    def flip(self, horizontal: bool = True, vertical: bool = False) -> tuple["CameraModel", Any]:
        """The camera of a flipped image, and the rotation to compose into the extrinsics.

        ``horizontal`` flips columns (``u' = width - 1 - u``, ``torch.flip(image, dims=[-1])``), ``vertical``
        flips rows (``v' = height - 1 - v``, ``dims=[-2]``).

        * **Both axes** is a 180 degree roll about the optical axis and is exact: the new camera has the
          same focal lengths, skew and distortion and the principal point
          ``(width - 1 - cx, height - 1 - cy)``; its frame is the old one rotated by
          ``R_z(pi) = diag(-1, -1, 1)``, so the new camera-to-world extrinsics are
          ``extrinsics @ flip_transform`` with the returned :class:`~geotok.groups.SE3`.
        * **One axis** mirrors the image, which no camera with positive focal lengths reproduces (a
          mirror is not a rotation). It is represented exactly by negating that focal length (and the
          skew for a horizontal flip); ``project``/``unproject`` honour it, the camera frame is unchanged
          (the returned transform is the identity), :attr:`is_mirrored` is ``True`` and
          :func:`geotok.rays.ray_frames` rejects the camera, because its ray frames would be
          left-handed. Mirroring breaks the SE(3) equivariance of a model; don't use it as an
          augmentation for one.
        * Neither axis returns an unchanged copy and the identity.

        Returns:
            ``(camera, flip_transform)``: the new camera and an ``SE3`` of shape ``()``.
        """
        from geotok.groups.se3 import SE3

        if not isinstance(horizontal, bool) or not isinstance(vertical, bool):
            raise TypeError("horizontal and vertical must be bools")
        K = self._K.clone()
        rot = torch.eye(3, dtype=self.dtype, device=self.device)
        if horizontal and vertical:
            K[..., 0, 2] = self.width - 1 - self._K[..., 0, 2]
            K[..., 1, 2] = self.height - 1 - self._K[..., 1, 2]
            rot = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=self.dtype, device=self.device))
        elif horizontal:
            # u' = W - 1 - u = -fx m_x - s m_y + (W - 1 - cx)
            K[..., 0, :] = -self._K[..., 0, :]
            K[..., 0, 2] = self.width - 1 - self._K[..., 0, 2]
        elif vertical:
            K[..., 1, :] = -self._K[..., 1, :]
            K[..., 1, 2] = self.height - 1 - self._K[..., 1, 2]
        transform = SE3.unchecked(rot, torch.zeros(3, dtype=self.dtype, device=self.device))
        return self._replace(K, self.width, self.height, allow_negative_focal=True), transform

    def _broadcast_replace(self, K: Tensor, width: int, height: int) -> "CameraModel":
        batch = K.shape[:-2]
        if batch != self.batch_shape:
            return self.expand(batch)._replace(K, width, height, allow_negative_focal=True)
        return self._replace(K, width, height, allow_negative_focal=True)

    # ------------------------------------------------------------------ tensor-like helpers
    def expand(self, batch_shape: Sequence[int]) -> "CameraModel":
        """The same camera(s) broadcast to ``batch_shape``."""
        batch_shape = torch.Size(batch_shape)
        return self._map(lambda p, trailing: p.expand(batch_shape + p.shape[p.ndim - trailing:]))

    def to(self, *args: Any, **kwargs: Any) -> "CameraModel":
        """Move/cast the parameters like :meth:`torch.Tensor.to` (floating dtypes only)."""
        return self._map(lambda p, trailing: p.to(*args, **kwargs))

    def detach(self) -> "CameraModel":
        """The same camera(s) with parameters detached from the autograd graph."""
        return self._map(lambda p, trailing: p.detach())

    def __getitem__(self, index: Any) -> "CameraModel":
        """Index the batch dimensions (ints, slices, index tensors; no Ellipsis)."""
        if index is Ellipsis or (isinstance(index, tuple) and any(i is Ellipsis for i in index)):
            raise TypeError("camera indexing does not support Ellipsis")
        if len(self.batch_shape) == 0:
            raise IndexError("cannot index a camera without batch dimensions")
        return self._map(lambda p, trailing: p[index])

    def _tensors(self) -> dict[str, tuple[Tensor, int]]:
        """Parameter tensors with their number of trailing (non-batch) dimensions."""
        return {"_K": (self._K, 2)}

    def _map(self, fn: Any) -> "CameraModel":
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        for key, (p, trailing) in self._tensors().items():
            setattr(new, key, fn(p, trailing))
        return new

    def __repr__(self) -> str:
        batch = f", batch_shape={tuple(self.batch_shape)}" if len(self.batch_shape) else ""
        return f"{type(self).__name__}(width={self.width}, height={self.height}{batch}, dtype={self.dtype})"
