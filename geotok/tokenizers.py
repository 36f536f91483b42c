"""Tokenizers: raw observations -> :class:`~geotok.tokens.GeometricTokens`.

* :class:`RayTokenizer`: an image feature map ``(B, C, H', W')`` from a calibrated camera becomes
  ``H' W'`` tokens. The features are a learned 1x1 projection of the feature map into the feature
  type's channels; they are read as *canonical* features, expressed in the cell's ray frame
  (:func:`~geotok.rays.ray_frames`), which is the token's pose.
* :class:`PoseTokenizer`: a pose (an end effector, say) and a state vector (the gripper opening)
  become one token at that pose whose features are a linear map of the state.
* :func:`tokenize_views`: any number and mix of cameras, each with its own model, resolution and
  (per-sample, possibly moving) extrinsics, tokenized and concatenated into one token set.

Both tokenizers are SE(3) equivariant by construction: the features do not depend on the
extrinsics or pose at all, and the poses transform as ``g @ pose`` when the scene (extrinsics or
end-effector pose) is transformed by ``g``.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor, nn

from geotok.cameras.base import CameraModel
from geotok.cameras.pinhole import PinholeCamera
from geotok.features import FeatureType
from geotok.groups.se3 import SE3
from geotok.groups.validation import values_checked
from geotok.rays import as_extrinsics, ray_frames
from geotok.tokens import GeometricTokens

__all__ = ["RayTokenizer", "PoseTokenizer", "tokenize_views"]


def _feature_type(value: Any) -> FeatureType:
    if isinstance(value, str):
        return FeatureType.parse(value)
    if not isinstance(value, FeatureType):
        raise TypeError(f"feature_type: expected a FeatureType or a str, got {type(value).__name__}")
    if value.dim == 0:
        raise ValueError("feature_type must have at least one channel")
    return value


def _cast_pose(pose: SE3, dtype: torch.dtype) -> SE3:
    if pose.dtype == dtype:
        return pose
    return SE3.unchecked(pose.rotation.to(dtype), pose.translation.to(dtype))


class RayTokenizer(nn.Module):
    """Feature map of a calibrated camera -> one geometric token per cell, posed at its ray frame.

    Args:
        in_channels: channels ``C`` of the feature map.
        feature_type: the tokens' :class:`~geotok.features.FeatureType` (or its string form).
        bias: whether the 1x1 projection has a bias.
        stride: default cell geometry of the feature maps (see :func:`~geotok.rays.cell_centers`;
            e.g. from :func:`~geotok.rays.conv_geometry` of the backbone); ``None`` with
            ``offset=None`` means the cells tile the image evenly.
        offset: see ``stride``.

    Shapes:
        ``forward(feature_map (*B, C, H', W'), camera, extrinsics)`` -> tokens of batch shape ``B``
        and ``H' W'`` tokens in row-major cell order. The camera's batch shape (per-sample intrinsics)
        and the extrinsics' batch shape (per-sample, e.g. a moving wrist camera) must broadcast to ``B``.
    """

    def __init__(self, in_channels: int, feature_type: FeatureType | str, *, bias: bool = True,
                 stride: Any = None, offset: Any = None) -> None:
        super().__init__()
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"in_channels: expected a positive int, got {in_channels!r}")
        self.in_channels = in_channels
        self.feature_type = _feature_type(feature_type)
        self.stride = stride
        self.offset = offset
        # a 1x1 convolution, stored as a linear map applied to channels-last cells (faster on CPU)
        self.proj = nn.Linear(in_channels, self.feature_type.dim, bias=bias)

    def forward(
        self,
        feature_map: Tensor,
        camera: CameraModel,
        extrinsics: Any,
        *,
        stride: Any = None,
        offset: Any = None,
        validate: bool = True,
    ) -> GeometricTokens:
        """Tokenize one camera's feature map.

        Args:
            feature_map: ``(*B, C, H', W')``, computed from the camera's image (``camera.width`` x
                ``camera.height``, after any crop or resize applied to the camera as well).
            camera: the camera model, batch shape broadcastable to ``B``.
            extrinsics: camera-to-world poses (OpenCV convention), ``SE3`` or ``(..., 4, 4)``, batch
                shape broadcastable to ``B``.
            stride: overrides the module's cell geometry for this call.
            offset: overrides the module's cell geometry for this call.
            validate: check the values of ``camera`` and ``extrinsics`` (see :func:`~geotok.rays.ray_frames`)
                and drop an all-valid mask. ``False`` is the trusted path for a camera and an ``SE3``
                validated where the data entered: no tensor value is read (no host-device
                synchronisation), and the mask is decided by the camera model alone: ``None`` for a
                pinhole (every pixel unprojects), the validity of every cell otherwise.

        Returns:
            :class:`~geotok.tokens.GeometricTokens` with features ``(*B, H' W', dim)`` and poses
            ``(*B, H' W')``; the mask is ``None`` unless some cells lie outside a fisheye's valid domain
            (with ``validate=False``: unless the camera is not a pinhole).
        """
        if not isinstance(feature_map, Tensor) or not feature_map.is_floating_point():
            raise TypeError("feature_map: expected a floating-point tensor of shape (*B, C, H', W')")
        if feature_map.ndim < 3 or feature_map.shape[-3] != self.in_channels:
            raise ValueError(
                f"feature_map must have shape (*B, {self.in_channels}, H', W'), got {tuple(feature_map.shape)}"
            )
        if not isinstance(camera, CameraModel):
            raise TypeError(f"camera: expected a geotok camera model, got {type(camera).__name__}")
        batch = feature_map.shape[:-3]
        Hf, Wf = feature_map.shape[-2:]
        if stride is None and offset is None:
            stride, offset = self.stride, self.offset
        if extrinsics is None:  # ray_frames would give camera-frame tokens: a tokenizer needs the pose
            as_extrinsics(extrinsics)
        # the extrinsics are checked (once) by ray_frames
        frames, valid = ray_frames(camera, extrinsics, feature_size=(Hf, Wf), stride=stride, offset=offset,
                                   return_valid=True, validate=validate)
        if len(frames.shape) - 1 > len(batch):
            raise ValueError(
                f"camera/extrinsics batch shape {tuple(frames.shape[:-1])} has more dimensions than the feature map's "
                f"batch shape {tuple(batch)}"
            )
        try:
            frames = frames.expand(*batch, Hf * Wf)
            valid = valid.expand(*batch, Hf * Wf)
        except RuntimeError:
            raise ValueError(
                f"camera/extrinsics batch shape {tuple(frames.shape[:-1])} does not broadcast to the feature map's "
                f"batch shape {tuple(batch)}"
            ) from None
        cells = feature_map.flatten(-2).transpose(-1, -2)  # (*B, H' W', C), row-major cells
        feats = self.proj(cells)  # (*B, H' W', dim)
        if not validate:  # trusted: decided by the camera model, no value read
            mask = None if isinstance(camera, PinholeCamera) else valid
        else:  # an all-valid mask is dropped eagerly; compiled code keeps it (same outputs, no graph break)
            mask = None if values_checked() and bool(valid.all()) else valid
        return GeometricTokens(feats, _cast_pose(frames, feats.dtype), self.feature_type, mask)

    def forward_views(self, views: Sequence[tuple[Tensor, CameraModel, Any]]) -> GeometricTokens:
        """Tokenize several cameras with this tokenizer and concatenate (see :func:`tokenize_views`)."""
        return tokenize_views(views, self)

    def extra_repr(self) -> str:
        return f"in_channels={self.in_channels}, feature_type='{self.feature_type}'"


def tokenize_views(
    views: Sequence[tuple[Tensor, CameraModel, Any]],
    tokenizer: RayTokenizer | Sequence[RayTokenizer],
) -> GeometricTokens:
    """Tokenize any number and mix of cameras and concatenate the tokens.

    Args:
        views: ``(feature_map, camera, extrinsics)`` per camera; each camera may have its own model,
            resolution, feature-map size and per-sample extrinsics. All feature maps share the batch
            shape ``B``.
        tokenizer: one :class:`RayTokenizer` for all views, or one per view (same feature type).

    Returns:
        Tokens of batch shape ``B`` with ``sum_k H'_k W'_k`` tokens, in the order of ``views``.
    """
    views = list(views)
    if not views:
        raise ValueError("views must contain at least one (feature_map, camera, extrinsics) triple")
    if isinstance(tokenizer, RayTokenizer):
        tokenizers = [tokenizer] * len(views)
    else:
        tokenizers = list(tokenizer)
        if len(tokenizers) != len(views):
            raise ValueError(f"got {len(tokenizers)} tokenizers for {len(views)} views; pass one or one per view")
    out = []
    for i, (view, tok) in enumerate(zip(views, tokenizers)):
        if not isinstance(view, (tuple, list)) or len(view) != 3:
            raise ValueError(f"views[{i}]: expected a (feature_map, camera, extrinsics) triple")
        out.append(tok(*view))
    return GeometricTokens.cat(out)


class PoseTokenizer(nn.Module):
    """A pose plus a state vector -> one geometric token at that pose.

    The features are ``Linear(state)`` (with bias), read as canonical features in the pose's frame;
    with ``state_dim = 0`` they are a learned constant.

    Args:
        state_dim: size of the state vector (e.g. gripper opening), ``>= 0``.
        feature_type: the token's :class:`~geotok.features.FeatureType` (or its string form).
        bias: whether the linear map has a bias (always ``True`` for ``state_dim = 0``).

    Shapes:
        ``forward(pose (*B), state (*B, state_dim))`` -> tokens of batch shape ``B`` with one token.
    """

    def __init__(self, state_dim: int, feature_type: FeatureType | str, *, bias: bool = True) -> None:
        super().__init__()
        if isinstance(state_dim, bool) or not isinstance(state_dim, int) or state_dim < 0:
            raise ValueError(f"state_dim: expected a non-negative int, got {state_dim!r}")
        self.state_dim = state_dim
        self.feature_type = _feature_type(feature_type)
        if state_dim > 0:
            self.linear: nn.Linear | None = nn.Linear(state_dim, self.feature_type.dim, bias=bias)
            self.constant = None
        else:
            self.linear = None
            self.constant = nn.Parameter(torch.zeros(self.feature_type.dim))

    def forward(self, pose: Any, state: Tensor | None = None, *, validate: bool = True) -> GeometricTokens:
        """Make the token.

        Args:
            pose: the token's pose (frame-to-world), ``SE3`` of batch shape ``B`` or ``(*B, 4, 4)``.
            state: ``(*B, state_dim)``; required when ``state_dim > 0``, must be ``None`` otherwise.
            validate: check the pose's values (:func:`~geotok.rays.as_extrinsics`); ``False`` trusts an
                ``SE3`` validated where the data entered (no host-device synchronisation).

        Returns:
            :class:`~geotok.tokens.GeometricTokens` with features ``(*B, 1, dim)`` and poses ``(*B, 1)``.
        """
        pose = as_extrinsics(pose, "pose", validate=validate)
        batch = pose.shape
        if self.linear is not None:
            if state is None:
                raise ValueError(f"state is required: shape (*B, {self.state_dim})")
            if not isinstance(state, Tensor) or not state.is_floating_point():
                raise TypeError("state: expected a floating-point tensor")
            if state.ndim < 1 or state.shape[-1] != self.state_dim:
                raise ValueError(f"state must have shape (*B, {self.state_dim}), got {tuple(state.shape)}")
            try:
                batch = torch.broadcast_shapes(batch, state.shape[:-1])
            except RuntimeError:
                raise ValueError(
                    f"state batch shape {tuple(state.shape[:-1])} does not broadcast with the pose's {tuple(pose.shape)}"
                ) from None
            feats = self.linear(state).expand(batch + (self.feature_type.dim,))
        else:
            if state is not None and (not isinstance(state, Tensor) or state.shape[-1] != 0):
                raise ValueError("state: expected None (or 0 channels) when state_dim = 0")
            assert self.constant is not None
            feats = self.constant.expand(batch + (self.feature_type.dim,))
        pose = pose.expand(*batch)
        feats = feats.unsqueeze(-2)
        return GeometricTokens(feats, _cast_pose(pose, feats.dtype).unsqueeze(-1), self.feature_type)

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}, feature_type='{self.feature_type}'"
