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
from geotok.cameras import camera_from_parameters
from geotok.groups import SE3
from geotok.nn import BlockConfig, GeometricTransformerEncoder

from raven.backbone import ResNetBackbone

__all__ = ["RavenEncoder", "eef_poses"]


def eef_poses(robots: Mapping[str, Mapping[str, Tensor]], names: Sequence[str]) -> SE3:
    """End-effector poses ``SE3 (B, To, A)`` from the batch's ``robots`` dict (arms in ``names`` order)."""
    poses = []
    for name in names:
        arm = robots[name]
        q = arm["eef_quat_wxyz"]
        q = q / q.norm(dim=-1, keepdim=True)  # float32 storage: renormalize before the unit check
        poses.append(SE3.from_pos_quat_wxyz(arm["eef_pos"], q))
    return SE3.stack(poses, dim=-1)


def _extrinsics(matrix: Tensor) -> SE3:
    """Camera-to-world poses from ``(..., 4, 4)`` matrices, re-orthonormalized (float32 storage)."""
    from geotok.groups import project_to_so3

    return SE3(project_to_so3(matrix[..., :3, :3]), matrix[..., :3, 3])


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

    def tokenize(self, obs: Mapping[str, Any], gripper_states: Sequence[Tensor]) -> GeometricTokens:
        """Observation -> input tokens (before the transformer), ``(B, To * N_step)``."""
        cams, robots = obs["cameras"], obs["robots"]
        missing = [c for c in self.cameras if c not in cams]
        if missing:
            raise ValueError(f"obs: cameras {missing} missing (has {sorted(cams)})")
        first = cams[self.cameras[0]]["rgb"]
        if first.ndim != 5 or first.shape[1] != self.n_obs_steps:
            raise ValueError(f"obs: rgb expected (B, {self.n_obs_steps}, 3, h, w), got {tuple(first.shape)}")
        B, To = first.shape[:2]
        dtype = self.step_embedding.dtype

        # 1 + 2: backbone and ray tokens, cameras of the same size in one backbone call
        by_size: dict[tuple[int, int], list[str]] = {}
        for c in self.cameras:
            by_size.setdefault(tuple(cams[c]["rgb"].shape[-2:]), []).append(c)
        feature_maps: dict[str, Tensor] = {}
        for (h, w), names in by_size.items():
            images = torch.cat([cams[c]["rgb"].reshape(B * To, 3, h, w) for c in names], 0)
            maps = self.backbone(images)
            for c, m in zip(names, maps.split(B * To, 0)):
                feature_maps[c] = m
        groups: list[GeometricTokens] = []  # each (B, To, n)
        for c, model in zip(self.cameras, self.camera_models):
            cam = cams[c]
            h, w = cam["rgb"].shape[-2:]
            dist = cam.get("distortion")
            dist = None if dist is None or model != "fisheye" else dist.to(dtype)
            camera = camera_from_parameters(model, cam["intrinsics"].to(dtype), dist, width=int(w), height=int(h))
            extrinsics = _extrinsics(cam["extrinsics"].to(dtype))  # (B, To)
            fmap = feature_maps[c].reshape((B, To) + feature_maps[c].shape[1:])
            groups.append(self.ray_tokenizers[c](fmap, camera, extrinsics))  # (B, To, H'W')

        # 3: one token per arm at its end effector
        poses = eef_poses({r: {k: v.to(dtype) for k, v in robots[r].items()} for r in self.robots}, self.robots)
        for a in range(len(self.robots)):
            groups.append(self.pose_tokenizers[a](poses[..., a], gripper_states[a].to(dtype)))  # (B, To, 1)

        # 4: per-step embedding on the scalar channels, then all steps in one token set
        tokens = GeometricTokens.cat(groups, dim=-1)  # (B, To, N_step)
        s = self.feature_type.scalars
        f = tokens.features
        f = torch.cat([f[..., :s] + self.step_embedding[:, None, :], f[..., s:]], -1)
        N = tokens.num_tokens
        mask = None if tokens.mask is None else tokens.mask.reshape(B, To * N)
        return GeometricTokens(f.reshape(B, To * N, -1), tokens.poses.reshape(B, To * N), self.feature_type, mask)

    def forward(self, obs: Mapping[str, Any], gripper_states: Sequence[Tensor]) -> GeometricTokens:
        return self.transformer(self.tokenize(obs, gripper_states))

