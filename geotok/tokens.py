r"""Geometric tokens: features in local frames, SE(3) poses and an optional mask.

A geometric token is a pair :math:`(z, g)` of a feature vector :math:`z` expressed in the local frame
of a pose :math:`g \in SE(3)` (the frame-to-world transform). The features are *canonical*: they do
not change when the whole scene moves; only the poses do. The global-frame features are
:math:`\rho(g)\,z` (:meth:`GeometricTokens.to_global`, "decanonicalize"), and features given in the
world frame are brought into the local frames by :math:`\rho(g)^{-1}` (:meth:`GeometricTokens.from_global`,
"canonicalize"). Under a global motion :math:`h` the tokens become :math:`(z, h g)`
(:meth:`GeometricTokens.transform`), so ``to_global`` is equivariant:
``tokens.transform(h).to_global() == rho(h) tokens.to_global()`` token by token.

Shapes: ``features (..., N, C)``, ``poses`` an :class:`~geotok.groups.se3.SE3` of shape ``(..., N)``,
``mask`` bool ``(..., N)`` or ``None`` (``True`` = the token is present). ``...`` is the batch shape,
``N`` the token axis, ``C = feature_type.dim``.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor

from geotok.features import FeatureParts, FeatureType
from geotok.groups.se3 import SE3

__all__ = ["GeometricTokens", "check_tokens"]


def _compose(a: SE3, b: SE3) -> SE3:
    """``a @ b`` with broadcasting of the batch shapes, without re-validating."""
    R = a.rotation @ b.rotation
    t = (a.rotation @ b.translation.unsqueeze(-1)).squeeze(-1) + a.translation
    return SE3.unchecked(R, t)


class GeometricTokens:
    """A set of geometric tokens (see the module notes).

    Args:
        features: canonical features, shape ``(..., N, C)`` with ``C == feature_type.dim``,
            floating point.
        poses: frame-to-world poses of the tokens, :class:`~geotok.groups.se3.SE3` of shape ``(..., N)``,
            same dtype and device as ``features``.
        feature_type: the :class:`~geotok.features.FeatureType` of the features (a string such as
            ``"8s+4v+4p"`` is parsed).
        mask: ``None`` (all tokens valid) or a bool tensor ``(..., N)``, ``True`` = valid, on the
            features' device.

    Attributes:
        features: canonical features ``(..., N, C)``.
        poses: SE3 ``(..., N)``.
        feature_type: the :class:`~geotok.features.FeatureType`.
        mask: bool ``(..., N)`` or ``None``.

    Raises:
        TypeError: an argument has the wrong type (features not a floating tensor, poses not an SE3,
            mask not bool).
        ValueError: shapes, batch shapes, dtypes or devices disagree; the message names the argument.

    Example:
        >>> import torch
        >>> from geotok import FeatureType, GeometricTokens
        >>> from geotok.groups import SE3
        >>> ft = FeatureType.parse("4s+2v+2p")
        >>> tokens = GeometricTokens(torch.randn(3, 5, ft.dim), SE3.random((3, 5)), ft)
        >>> tokens.transform(SE3.random((3,))).features is tokens.features
        True
    """

    __slots__ = ("features", "poses", "feature_type", "mask")

    features: Tensor
    poses: SE3
    feature_type: FeatureType
    mask: Tensor | None

    def __init__(self, features: Tensor, poses: SE3, feature_type: FeatureType | str, mask: Tensor | None = None) -> None:
        if isinstance(feature_type, str):
            feature_type = FeatureType.parse(feature_type)
        if not isinstance(feature_type, FeatureType):
            raise TypeError(f"feature_type: expected a FeatureType or a str, got {type(feature_type).__name__}")
        if not isinstance(features, Tensor):
            raise TypeError(f"features: expected a torch.Tensor, got {type(features).__name__}")
        if not features.is_floating_point():
            raise TypeError(f"features: expected a floating-point tensor, got dtype {features.dtype}")
        if features.ndim < 2:
            raise ValueError(f"features must have shape (..., N, C), got {tuple(features.shape)}")
        if features.shape[-1] != feature_type.dim:
            raise ValueError(
                f"features has {features.shape[-1]} channels (shape {tuple(features.shape)}) but feature_type "
                f"{str(feature_type)!r} has dim {feature_type.dim}"
            )
        if not isinstance(poses, SE3):
            raise TypeError(f"poses: expected a geotok.groups.SE3, got {type(poses).__name__}")
        if tuple(poses.shape) != tuple(features.shape[:-1]):
            raise ValueError(
                f"poses must have shape {tuple(features.shape[:-1])} (the features' batch shape and token "
                f"count, features shape {tuple(features.shape)}), got {tuple(poses.shape)}"
            )
        if poses.dtype != features.dtype:
            raise ValueError(f"poses has dtype {poses.dtype} but features has dtype {features.dtype}; use .to()")
        if poses.device != features.device:
            raise ValueError(f"poses is on {poses.device} but features is on {features.device}; use .to()")
        if mask is not None:
            if not isinstance(mask, Tensor):
                raise TypeError(f"mask: expected a bool torch.Tensor or None, got {type(mask).__name__}")
            if mask.dtype != torch.bool:
                raise TypeError(f"mask must have dtype torch.bool (True = valid token), got {mask.dtype}")
            if tuple(mask.shape) != tuple(features.shape[:-1]):
                raise ValueError(
                    f"mask must have shape {tuple(features.shape[:-1])} (batch shape and token count), "
                    f"got {tuple(mask.shape)}"
                )
            if mask.device != features.device:
                raise ValueError(f"mask is on {mask.device} but features is on {features.device}")
        self.features = features
        self.poses = poses
        self.feature_type = feature_type
        self.mask = mask

    # -- basic properties ------------------------------------------------------------------------

    @property
    def batch_shape(self) -> torch.Size:
        """The batch shape ``...`` (without the token axis)."""
        return self.features.shape[:-2]

    @property
    def num_tokens(self) -> int:
        """``N``, the number of tokens per batch element."""
        return self.features.shape[-2]

    @property
    def dtype(self) -> torch.dtype:
        return self.features.dtype

    @property
    def device(self) -> torch.device:
        return self.features.device

    def __len__(self) -> int:
        """The number of tokens ``N`` (not the batch size)."""
        return self.num_tokens

    def valid_mask(self) -> Tensor:
        """The mask, or an all-``True`` bool tensor ``(..., N)`` when there is none."""
        if self.mask is not None:
            return self.mask
        return torch.ones(self.features.shape[:-1], dtype=torch.bool, device=self.device)

    def split(self) -> FeatureParts:
        """:meth:`FeatureType.split` of the canonical (local-frame) features."""
        return self.feature_type.split(self.features)

    # -- frames ------------------------------------------------------------------------------------

    def to_global(self) -> Tensor:
        r"""Features in the world frame, :math:`\rho(g_i)\,z_i` per token (decanonicalize).

        Returns:
            Tensor ``(..., N, C)`` laid out by :attr:`feature_type`.
        """
        return self.feature_type.apply(self.poses, self.features)

    @classmethod
    def from_global(
        cls,
        global_features: Tensor,
        poses: SE3,
        feature_type: FeatureType | str,
        mask: Tensor | None = None,
    ) -> "GeometricTokens":
        r"""Tokens from world-frame features, :math:`z_i = \rho(g_i)^{-1} f_i` (canonicalize).

        Args:
            global_features: ``(..., N, C)`` in the world frame.
            poses: SE3 ``(..., N)``.
            feature_type: type of the features.
            mask: optional bool ``(..., N)``.
        """
        if isinstance(feature_type, str):
            feature_type = FeatureType.parse(feature_type)
        if not isinstance(feature_type, FeatureType):
            raise TypeError(f"feature_type: expected a FeatureType or a str, got {type(feature_type).__name__}")
        feature_type.check_features(global_features, "global_features")
        if not isinstance(poses, SE3):
            raise TypeError(f"poses: expected a geotok.groups.SE3, got {type(poses).__name__}")
        if tuple(poses.shape) != tuple(global_features.shape[:-1]):
            raise ValueError(
                f"poses must have shape {tuple(global_features.shape[:-1])} (global_features shape "
                f"{tuple(global_features.shape)} without channels), got {tuple(poses.shape)}"
            )
        if poses.dtype != global_features.dtype:
            raise ValueError(
                f"poses has dtype {poses.dtype} but global_features has dtype {global_features.dtype}; use .to()"
            )
        local = feature_type.apply_inverse(poses, global_features)
        return cls(local, poses, feature_type, mask)

    def transform(self, g: SE3) -> "GeometricTokens":
        """Global action: poses become ``g @ poses``, features (canonical) are unchanged.

        Args:
            g: SE3 whose shape broadcasts with the batch shape ``...`` (it is unsqueezed over the
                token axis, so ``g`` of shape ``()`` moves everything and ``(B,)`` moves each batch
                element); the result keeps the tokens' batch shape.

        Raises:
            TypeError: ``g`` is not an SE3.
            ValueError: ``g``'s shape does not broadcast to the batch shape.
        """
        if not isinstance(g, SE3):
            raise TypeError(f"g: expected a geotok.groups.SE3, got {type(g).__name__}")
        batch = tuple(self.batch_shape)
        gshape = tuple(g.shape)
        try:
            ok = tuple(torch.broadcast_shapes(gshape, batch)) == batch
        except RuntimeError:
            ok = False
        if not ok:
            raise ValueError(f"g has shape {gshape}, which does not broadcast to the tokens' batch shape {batch}")
        R = g.rotation.to(dtype=self.dtype, device=self.device)
        t = g.translation.to(dtype=self.dtype, device=self.device)
        ge = SE3.unchecked(R.unsqueeze(-3), t.unsqueeze(-2))
        poses = _compose(ge, self.poses)
        return GeometricTokens(self.features, poses, self.feature_type, self.mask)

    # -- construction helpers ------------------------------------------------------------------

    def with_features(self, features: Tensor, feature_type: FeatureType | str | None = None) -> "GeometricTokens":
        """Same poses and mask, new canonical features (of ``feature_type``, default the current type)."""
        return GeometricTokens(features, self.poses, self.feature_type if feature_type is None else feature_type, self.mask)

    def with_mask(self, mask: Tensor | None) -> "GeometricTokens":
        """Same features and poses, new mask (``None`` for all valid)."""
        return GeometricTokens(self.features, self.poses, self.feature_type, mask)

    @staticmethod
    def cat(tokens: Sequence["GeometricTokens"], dim: int = -1) -> "GeometricTokens":
        """Concatenate token sets of the same feature type along the token axis.

        Args:
            tokens: non-empty sequence of :class:`GeometricTokens` with equal feature types, batch
                shapes, dtypes and devices.
            dim: the token axis; ``-1`` (or ``len(batch_shape)``) is the only axis supported: batch
                axes cannot be concatenated here (they would mix token counts).

        Returns:
            Tokens with ``N = sum N_k``. The mask is ``None`` if no input has one; otherwise missing
            masks count as all valid.
        """
        try:
            items = list(tokens)
        except TypeError:
            raise TypeError(f"tokens: expected a sequence of GeometricTokens, got {type(tokens).__name__}") from None
        if not items:
            raise ValueError("tokens must contain at least one GeometricTokens")
        for i, t in enumerate(items):
            if not isinstance(t, GeometricTokens):
                raise TypeError(f"tokens[{i}]: expected a GeometricTokens, got {type(t).__name__}")
        first = items[0]
        nb = len(first.batch_shape)
        if dim not in (-1, nb):
            raise ValueError(f"dim: expected the token axis (-1 or {nb}), got {dim}")
        for i, t in enumerate(items[1:], start=1):
            if t.feature_type != first.feature_type:
                raise ValueError(
                    f"tokens[{i}] has feature type {str(t.feature_type)!r}, tokens[0] has "
                    f"{str(first.feature_type)!r}; cat needs one feature type"
                )
            if t.batch_shape != first.batch_shape:
                raise ValueError(
                    f"tokens[{i}] has batch shape {tuple(t.batch_shape)}, tokens[0] has {tuple(first.batch_shape)}"
                )
            if t.dtype != first.dtype or t.device != first.device:
                raise ValueError(
                    f"tokens[{i}] has dtype/device {t.dtype}/{t.device}, tokens[0] has {first.dtype}/{first.device}"
                )
        if len(items) == 1:
            return first
        features = torch.cat([t.features for t in items], dim=-2)
        poses = SE3.unchecked(
            torch.cat([t.poses.rotation for t in items], dim=-3),
            torch.cat([t.poses.translation for t in items], dim=-2),
        )
        mask = None
        if any(t.mask is not None for t in items):
            mask = torch.cat([t.valid_mask() for t in items], dim=-1)
        return GeometricTokens(features, poses, first.feature_type, mask)

    # -- indexing and moves ------------------------------------------------------------------------

    def __getitem__(self, index: Any) -> "GeometricTokens":
        """Index the batch axes; the token axis is kept unless addressed explicitly.

        The entries of the index address the batch axes ``...`` first, in order:
        ``tokens[i]``, ``tokens[1:3]``, ``tokens[idx]`` (an index tensor) or ``tokens[sel]`` (a 1-D bool
        tensor over the first batch axis) select batch elements; integer entries drop batch axes.
        Only an index with one entry more than there are batch axes reaches the token axis: with
        batch shape ``(B,)``, ``tokens[:, 2:5]`` keeps tokens 2 to 4 of every element (for tokens
        without batch axes, ``tokens[2:5]``). The token entry must keep the axis (a slice, a list or
        an index tensor, not an int). ``Ellipsis`` and ``None`` are not supported.

        Raises:
            IndexError: too many entries, ``Ellipsis``/``None``, an int on the token axis, or a
                multi-dimensional bool index.
        """
        nb = len(self.batch_shape)
        idx = index if isinstance(index, tuple) else (index,)
        if any(i is Ellipsis for i in idx) or any(i is None for i in idx):
            raise IndexError("GeometricTokens indexing supports neither Ellipsis nor None; index batch axes explicitly")
        if len(idx) > nb + 1:
            raise IndexError(f"too many indices ({len(idx)}) for batch shape {tuple(self.batch_shape)} plus the token axis")
        token_index: Any = slice(None)
        if len(idx) == nb + 1:
            token_index = idx[-1]
            idx = idx[:-1]
            scalar = (
                token_index.ndim == 0
                if isinstance(token_index, Tensor)
                else hasattr(type(token_index), "__index__")  # int, bool, numpy integers
            )
            if scalar:
                raise IndexError("an integer index on the token axis would drop it; use a slice such as i:i+1")
        for i in idx:
            if isinstance(i, Tensor) and i.dtype == torch.bool and i.ndim > 1:
                raise IndexError("multi-dimensional boolean indices over the batch are not supported")
        full = tuple(idx) + (slice(None),) * (nb - len(idx))
        # apply the batch index first, then the token index on the (new) token axis
        features = self.features[full]
        rot = self.poses.rotation[full]
        trans = self.poses.translation[full]
        mask = self.mask[full] if self.mask is not None else None
        if not (isinstance(token_index, slice) and token_index == slice(None)):
            features = features[..., token_index, :]
            rot = rot[..., token_index, :, :]
            trans = trans[..., token_index, :]
            if mask is not None:
                mask = mask[..., token_index]
        return GeometricTokens(features, SE3.unchecked(rot, trans), self.feature_type, mask)

    def to(self, *args: Any, **kwargs: Any) -> "GeometricTokens":
        """Move features and poses like :meth:`torch.Tensor.to` (the mask moves device only, stays bool)."""
        features = self.features.to(*args, **kwargs)
        if not features.is_floating_point():
            raise TypeError(f"GeometricTokens.to: features must stay floating point, got dtype {features.dtype}")
        poses = SE3.unchecked(
            self.poses.rotation.to(device=features.device, dtype=features.dtype),
            self.poses.translation.to(device=features.device, dtype=features.dtype),
        )
        mask = self.mask.to(device=features.device) if self.mask is not None else None
        return GeometricTokens(features, poses, self.feature_type, mask)

    def mark_dynamic(self, *, batch: bool = False) -> "GeometricTokens":
        """Mark the token axis (and with ``batch`` the batch axes) of every tensor dynamic for
        :func:`torch.compile`, so a compiled function does not recompile for a new number of tokens.

        Calls :func:`torch._dynamo.mark_dynamic` on the features, the poses' rotation and
        translation and the mask (in place, on these tensors) and returns ``self``.
        """
        import torch._dynamo

        nb = len(self.batch_shape)
        axes = list(range(nb)) + [nb] if batch else [nb]
        for t in (self.features, self.poses.rotation, self.poses.translation, self.mask):
            if t is not None:
                torch._dynamo.mark_dynamic(t, axes)
        return self

    def detach(self) -> "GeometricTokens":
        """Detach features and poses from the autograd graph."""
        poses = SE3.unchecked(self.poses.rotation.detach(), self.poses.translation.detach())
        return GeometricTokens(self.features.detach(), poses, self.feature_type, self.mask)

    def __repr__(self) -> str:
        mask = "None" if self.mask is None else f"{int(self.mask.sum())}/{self.mask.numel()} valid"
        return (
            f"GeometricTokens(batch_shape={tuple(self.batch_shape)}, num_tokens={self.num_tokens}, "
            f"feature_type={str(self.feature_type)!r}, dtype={self.dtype}, device={self.device}, mask={mask})"
        )


def check_tokens(tokens: object, name: str, feature_type: FeatureType) -> GeometricTokens:
    """``tokens`` if they are :class:`GeometricTokens` of ``feature_type`` (a static check: no tensor is read).

    Raises:
        TypeError: ``tokens`` are not :class:`GeometricTokens` (the message names ``name``).
        ValueError: their feature type is not ``feature_type``.
    """
    if not isinstance(tokens, GeometricTokens):
        raise TypeError(f"{name}: expected GeometricTokens, got {type(tokens).__name__}")
    if tokens.feature_type != feature_type:
        raise ValueError(f"{name}: expected feature type {str(feature_type)!r}, got {str(tokens.feature_type)!r}")
    return tokens
