"""The pinhole camera model (no distortion)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from geotok.cameras.base import CameraModel, as_float_tensor

__all__ = ["PinholeCamera", "intrinsics_matrix"]


def intrinsics_matrix(fx: Any, fy: Any, cx: Any, cy: Any, skew: Any = 0.0) -> Tensor:
    """Assemble ``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`` from broadcastable values.

    Returns:
        ``(..., 3, 3)`` with ``...`` the broadcast shape of the arguments.
    """
    vals = [as_float_tensor(v, n) for v, n in ((fx, "fx"), (fy, "fy"), (cx, "cx"), (cy, "cy"), (skew, "skew"))]
    dtype = vals[0].dtype
    for v in vals[1:]:
        dtype = torch.promote_types(dtype, v.dtype)
    vals = [v.to(dtype) for v in vals]
    fx, fy, cx, cy, s = torch.broadcast_tensors(*vals)
    zero, one = torch.zeros_like(fx), torch.ones_like(fx)
    rows = [torch.stack([fx, s, cx], -1), torch.stack([zero, fy, cy], -1), torch.stack([zero, zero, one], -1)]
    return torch.stack(rows, dim=-2)


def _intrinsics_from_args(intrinsics: Any, fx: Any, fy: Any, cx: Any, cy: Any, skew: Any) -> Tensor:
    given = [v is not None for v in (fx, fy, cx, cy)]
    if intrinsics is not None:
        if any(given) or skew is not None:
            raise ValueError("pass either intrinsics or fx, fy, cx, cy (and skew), not both")
        return intrinsics
    if not all(given):
        raise ValueError("pass intrinsics (a (..., 3, 3) matrix) or all of fx, fy, cx, cy")
    return intrinsics_matrix(fx, fy, cx, cy, 0.0 if skew is None else skew)


class PinholeCamera(CameraModel):
    """Pinhole camera: ``m = (X / Z, Y / Z)``, ``[u, v, 1] = K [m, 1]``.

    Args:
        intrinsics: ``K``, shape ``(..., 3, 3)``; or give ``fx, fy, cx, cy`` (and optionally ``skew``)
            as numbers or broadcastable tensors instead.
        width: image width in pixels.
        height: image height in pixels.
        validate: check the parameters (see :class:`~geotok.cameras.base.CameraModel`).
        allow_negative_focal: accept negative focal lengths (mirrored images).

    Projection is valid for points strictly in front of the camera (``Z > 0``); every pixel
    unprojects to a valid ray ``normalize(m_x, m_y, 1)``.

    Example:
        >>> cam = PinholeCamera(fx=100.0, fy=100.0, cx=41.5, cy=41.5, width=84, height=84)
        >>> d, valid = cam.unproject(torch.tensor([41.5, 41.5]))
        >>> d.tolist()
        [0.0, 0.0, 1.0]
    """

    model = "pinhole"

    def __init__(
        self,
        intrinsics: Tensor | None = None,
        *,
        width: int,
        height: int,
        fx: Any = None,
        fy: Any = None,
        cx: Any = None,
        cy: Any = None,
        skew: Any = None,
        validate: bool = True,
        allow_negative_focal: bool = False,
    ) -> None:
        K = _intrinsics_from_args(intrinsics, fx, fy, cx, cy, skew)
        super().__init__(K, width=width, height=height, validate=validate, allow_negative_focal=allow_negative_focal)

    def _direction_to_normalized(self, points: Tensor, params: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        z = points[..., 2]
        valid = z > 0
        z_safe = torch.where(valid, z, torch.ones_like(z))
        return points[..., :2] / z_safe.unsqueeze(-1), valid

    def _normalized_to_direction(
        self, m: Tensor, params: dict[str, Tensor], *, jacobian: bool
    ) -> tuple[Tensor, Tensor | None, Tensor]:
        ray = torch.cat([m, torch.ones_like(m[..., :1])], dim=-1)
        n = torch.linalg.vector_norm(ray, dim=-1, keepdim=True)  # >= 1: no division by zero
        d = ray / n
        valid = torch.isfinite(d).all(-1)
        jac = None
        if jacobian:
            # d(ray / |ray|) / dm_j = (e_j - d d_j) / |ray|
            eye = torch.eye(3, 2, dtype=d.dtype, device=d.device)
            jac = (eye - d.unsqueeze(-1) * d[..., :2].unsqueeze(-2)) / n.unsqueeze(-1)
        return d, jac, valid
