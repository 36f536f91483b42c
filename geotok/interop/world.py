"""Tokens <-> world-frame tensors that transform by the rotation alone (the common bridge).

Layout of a world-frame tensor: the :class:`~geotok.FeatureType` layout
``[scalars | vectors | points | irreps]`` with every part moved to the world and the points taken
relative to a centre ``c`` (``(..., 3)``). Under a global ``g = (R, t)`` the tokens' poses become
``g @ P``, the centre ``R c + t``, and the world-frame tensor ``D(R) x`` block by block.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from geotok.features import FeatureType
from geotok.groups.se3 import SE3
from geotok.nn.functional import masked_mean_translation
from geotok.tokens import GeometricTokens

__all__ = ["WorldFrame", "to_world", "from_world"]


@dataclass(frozen=True)
class WorldFrame:
    """What :func:`from_world` needs to turn a world-frame tensor back into tokens.

    Attributes:
        poses: the tokens' poses, SE3 ``(..., N)``.
        mask: bool ``(..., N)`` or ``None``.
        center: the world point ``(..., 3)`` the points were taken relative to.
    """

    poses: SE3
    mask: Tensor | None
    center: Tensor

    @property
    def positions(self) -> Tensor:
        """Token origins relative to the centre, ``(..., N, 3)``: vectors (e3nn ``1o``), for
        modules that also need where the tokens are (graph convolutions, spherical harmonics)."""
        return self.poses.translation - self.center[..., None, :]


def _center(tokens: GeometricTokens, center: str | Tensor | None) -> Tensor:
    t = tokens.poses.translation
    if center is None:
        return torch.zeros(t.shape[:-2] + (3,), dtype=t.dtype, device=t.device)
    if isinstance(center, str):
        if center != "mean":
            raise ValueError(f"center: expected 'mean', None or a tensor (..., 3), got {center!r}")
        return masked_mean_translation(t, tokens.mask)
    if not isinstance(center, Tensor) or tuple(center.shape) != tuple(t.shape[:-2]) + (3,):
        got = tuple(center.shape) if isinstance(center, Tensor) else type(center).__name__
        raise ValueError(f"center: expected 'mean', None or a tensor of shape {tuple(t.shape[:-2]) + (3,)}, got {got}")
    return center.to(dtype=t.dtype, device=t.device)


def to_world(tokens: GeometricTokens, *, center: str | Tensor | None = "mean") -> tuple[Tensor, WorldFrame]:
    """World-frame features of ``tokens`` with points relative to a centre.

    Args:
        tokens: ``(..., N)`` tokens of any feature type.
        center: ``"mean"`` (the mean origin of the valid tokens: the result transforms by ``R``
            alone, so an SO(3)-equivariant module on it gives an SE(3)-equivariant pipeline),
            ``None`` (the world origin: only equivariant under rotations about it) or a tensor
            ``(..., 3)`` that moves with the scene.

    Returns:
        ``(x, frame)``: ``x (..., N, C)`` laid out by ``tokens.feature_type``, and the
        :class:`WorldFrame` for :func:`from_world`.
    """
    if not isinstance(tokens, GeometricTokens):
        raise TypeError(f"tokens: expected GeometricTokens, got {type(tokens).__name__}")
    c = _center(tokens, center)
    x = tokens.to_global()
    ft = tokens.feature_type
    if ft.points:
        sl = ft.point_slice
        pts = x[..., sl].reshape(*x.shape[:-1], ft.points, 3) - c[..., None, None, :]
        x = torch.cat([x[..., : sl.start], pts.reshape(*x.shape[:-1], ft.point_dim), x[..., sl.stop :]], dim=-1)
    return x, WorldFrame(tokens.poses, tokens.mask, c)


def from_world(x: Tensor, frame: WorldFrame, feature_type: FeatureType | str) -> GeometricTokens:
    """Inverse of :func:`to_world`: world-frame features ``x (..., N, C)`` back to tokens.

    The points of ``x`` are relative to ``frame.center``; the result has ``frame``'s poses and mask
    and canonical features of ``feature_type``.
    """
    if isinstance(feature_type, str):
        feature_type = FeatureType.parse(feature_type)
    if not isinstance(frame, WorldFrame):
        raise TypeError(f"frame: expected the WorldFrame returned by to_world, got {type(frame).__name__}")
    feature_type.check_features(x, "x")
    if tuple(x.shape[:-1]) != tuple(frame.poses.shape):
        raise ValueError(
            f"x: expected shape {tuple(frame.poses.shape) + (feature_type.dim,)} (the frame's batch shape and "
            f"token count), got {tuple(x.shape)}"
        )
    if feature_type.points:
        sl = feature_type.point_slice
        pts = x[..., sl].reshape(*x.shape[:-1], feature_type.points, 3) + frame.center.to(x.dtype)[..., None, None, :]
        x = torch.cat([x[..., : sl.start], pts.reshape(*x.shape[:-1], feature_type.point_dim), x[..., sl.stop :]], dim=-1)
    poses = frame.poses.to(dtype=x.dtype)
    return GeometricTokens.from_global(x, poses, feature_type, frame.mask)
