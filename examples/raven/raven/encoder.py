"""The RAVEN observation encoder: cameras + end effectors -> geometric tokens -> transformer.

For every observation step (``To = 2``: t-1 and t):

1. each camera's (cropped) image goes through the ResNet backbone, giving a ``H' x W'`` feature map
   (5 x 5 for a 76 x 76 crop);
2. a :class:`geotok.RayTokenizer` (one per camera) turns the map into ``H' W'`` tokens: a learned
   1 x 1 projection gives the features, the camera model with the *crop-adjusted* intrinsics and
   that step's extrinsics gives every cell a pose (origin at the camera centre, z along the ray
   through the cell centre);
3. a :class:`geotok.PoseTokenizer` (one per arm) makes one token posed at the end effector, its
   features a linear map of the (normalized) gripper state;
4. a learned per-step scalar is added to the scalar channels of that step's tokens.

The tokens of both steps go through a :class:`geotok.nn.GeometricTransformerEncoder`. Images,
intrinsics and gripper states are invariant; only the camera extrinsics and the end-effector poses
carry the world frame, and they enter as token poses alone, never as features, so the output
tokens' features are invariant and their poses move with any global ``g`` (section 4.3).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
from torch import Tensor, nn

from geotok import FeatureType, GeometricTokens, PoseTokenizer, RayTokenizer
from geotok.nn import BlockConfig, GeometricTransformerEncoder

from raven.backbone import ResNetBackbone
from raven.observation import Observation, ObservationProcessor

__all__ = ["RavenEncoder"]


class RavenEncoder(nn.Module):
    """Observation history -> geometric tokens.

    Args:
        cameras: camera names (order of the tokens).
        camera_models: model name per camera (``"pinhole"``, ``"fisheye"``, ``"equidistant"``).
        robots: arm names.
        gripper_dims: gripper state size per arm.
        feature_type: the token feature type (paper: ``64s+64v+64p``).
        backbone: the image backbone (shared by all cameras).
        n_obs_steps: ``To``.
        num_blocks: transformer blocks.
        block: the :class:`geotok.nn.BlockConfig` of every block (RAVEN's:
            :meth:`raven.config.ModelConfig.block_config`).

    Input (batch ``B``): ``obs`` as in the "Training samples" contract (``rgb (B, To, 3, h, w)``, ...)
    and the normalized gripper states, one ``(B, To, G_a)`` tensor per arm.
    Output: :class:`~geotok.GeometricTokens` of shape ``(B, To * (sum_c H'_c W'_c + A))``.
    """

    def __init__(
        self,
        *,
        cameras: Sequence[str],
        camera_models: Sequence[str],
        robots: Sequence[str],
        gripper_dims: Sequence[int],
        feature_type: FeatureType | str,
        backbone: ResNetBackbone,
        n_obs_steps: int = 2,
        num_blocks: int = 2,
        block: BlockConfig,
    ) -> None:
        super().__init__()
        if len(cameras) == 0:
            raise ValueError("cameras: RAVEN needs at least one calibrated camera")
        if len(camera_models) != len(cameras):
            raise ValueError(f"camera_models: expected one model per camera ({len(cameras)}), got {len(camera_models)}")
        if len(robots) == 0 or len(gripper_dims) != len(robots):
            raise ValueError(f"robots, gripper_dims: expected one gripper size per arm, got {robots} and {gripper_dims}")
        self.feature_type = FeatureType.parse(feature_type) if isinstance(feature_type, str) else feature_type
        if self.feature_type.scalars < 1:
            raise ValueError(f"feature_type: needs scalar channels for the step embedding, got {self.feature_type}")
        self.cameras, self.camera_models = list(cameras), list(camera_models)
        self.robots, self.gripper_dims = list(robots), [int(g) for g in gripper_dims]
        self.n_obs_steps = int(n_obs_steps)
        #: validates an observation dict once and builds its typed form (camera models, SE3 poses)
        self.processor = ObservationProcessor(self.cameras, self.camera_models, self.robots, self.gripper_dims,
                                              self.n_obs_steps)
        self.backbone = backbone
        geometry = backbone.feature_geometry()
        self.ray_tokenizers = nn.ModuleDict(
            {
                c: RayTokenizer(backbone.out_channels, self.feature_type, stride=geometry.stride, offset=geometry.offset)
                for c in self.cameras
            }
        )
        self.pose_tokenizers = nn.ModuleList([PoseTokenizer(g, self.feature_type) for g in self.gripper_dims])
        self.step_embedding = nn.Parameter(torch.zeros(self.n_obs_steps, self.feature_type.scalars))
        nn.init.normal_(self.step_embedding, std=0.02)
        self.transformer = GeometricTransformerEncoder(self.feature_type, num_blocks, block)

    def tokenize(self, obs: Observation | Mapping[str, Any], gripper_states: Sequence[Tensor]) -> GeometricTokens:
        """Observation -> input tokens (before the transformer), ``(B, To * N_step)``.

        ``obs`` is an :class:`~raven.observation.Observation` (trusted: nothing is validated again, no
        host-device synchronisation) or the observation dict, which :attr:`processor` validates first.
        """
        obs = self.processor(obs, dtype=self.step_embedding.dtype)
        B, To = obs.batch_shape
        dtype = self.step_embedding.dtype

        # 1 + 2: backbone and ray tokens, cameras of the same size in one backbone call
        views = obs.cameras
        by_size: dict[tuple[int, int], list[str]] = {}
        for c in self.cameras:
            by_size.setdefault(tuple(views[c].image.shape[-2:]), []).append(c)
        feature_maps: dict[str, Tensor] = {}
        for (h, w), names in by_size.items():
            images = torch.cat([views[c].image.reshape(B * To, 3, h, w) for c in names], 0)
            maps = self.backbone(images)
            for c, m in zip(names, maps.split(B * To, 0)):
                feature_maps[c] = m
        groups: list[GeometricTokens] = []  # each (B, To, n)
        for c in self.cameras:
            fmap = feature_maps[c].reshape((B, To) + feature_maps[c].shape[1:])
            view = views[c]  # camera model and SE3 (B, To), validated by the processor
            groups.append(self.ray_tokenizers[c](fmap, view.camera, view.extrinsics, validate=False))  # (B, To, H'W')

        # 3: one token per arm at its end effector
        poses = obs.eef_poses(self.robots)  # (B, To, A)
        for a in range(len(self.robots)):
            groups.append(self.pose_tokenizers[a](poses[..., a], gripper_states[a].to(dtype), validate=False))  # (B, To, 1)

        # 4: per-step embedding on the scalar channels, then all steps in one token set
        tokens = GeometricTokens.cat(groups, dim=-1)  # (B, To, N_step)
        s = self.feature_type.scalars
        f = tokens.features
        f = torch.cat([f[..., :s] + self.step_embedding[:, None, :], f[..., s:]], -1)
        N = tokens.num_tokens
        mask = None if tokens.mask is None else tokens.mask.reshape(B, To * N)
        return GeometricTokens(f.reshape(B, To * N, -1), tokens.poses.reshape(B, To * N), self.feature_type, mask)

    def forward(self, obs: Observation | Mapping[str, Any], gripper_states: Sequence[Tensor]) -> GeometricTokens:
        """Observation (see :meth:`tokenize`) -> output tokens of the transformer, ``(B, To * N_step)``."""
        return self.transformer(self.tokenize(obs, gripper_states))

