"""RAVEN-abs (appendix D): RAVEN's encoder, an EquiBot-style decoder of absolute world-frame targets.

1. The observation history goes through RAVEN's encoder (:class:`raven.encoder.RavenEncoder`): scene tokens
   whose features are invariant and whose poses move with the world.
2. The tokens are decanonicalized to the world frame and averaged (:class:`geotok.nn.GlobalPool`): scalars
   ``(B, s)``, vectors ``(B, v, 3)``, points ``(B, p, 3)``. The offset ``o (B, 3)`` is the mean of the points.
3. An SO(3)-equivariant conditional 1D U-Net (:class:`~raven.policies.raven_abs.unet.EquivariantUnet1d`) is
   trained with flow matching (:class:`raven.flow.FlowMatching`, noise at t = 0) on the chunk of absolute
   targets, per arm and step: the position relative to ``o`` (times a fitted isotropic scale), the two 6D
   rotation columns (vectors) and the normalized gripper command (a scalar). Its conditions: the pooled
   scalars and the time embedding (scalars), the pooled vectors and the centred points ``p - o`` (vectors).
4. Sampling integrates the velocity from noise; positions come back as ``x / scale + o``.

Under a global ``g = (R, t)``: the pooled scalars are unchanged, the vectors and ``p - o`` rotate by ``R``, ``o``
moves as a point, so (with the noise rotated by ``R``, which leaves its isotropic distribution unchanged) the
sampled positions move as points and the rotations are left-multiplied by ``R``: the targets are equivariant.
The start noise is drawn (or given) in each arm's current end-effector frame and rotated into the world by
the end effector's rotation (:meth:`RavenAbsModel.noise_to_world`): the same numbers then give the same
sample moved by ``g`` in any world frame, so a seeded rollout is equivariant episode for episode, not only in
distribution. Training is unchanged (the isotropic noise has the same distribution in every frame).
The scales (a scalar for all positions, min-max for the gripper) do not break it; a per-axis normalization of
world-frame positions would.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from geotok import FeatureType
from geotok.groups import matrix_to_quat_wxyz, quat_wxyz_to_matrix, rot6d_to_matrix
from geotok.nn import GlobalPool
from geotok.nn.embedding import SinusoidalTimeEmbedding

from raven.actions import ACTION_DIM, GRIPPER, ROTATION, TRANSLATION, absolute_to_vectors
from raven.backbone import build_backbone
from raven.encoder import RavenEncoder
from raven.flow import FlowMatching, action_loss_weights, weighted_action_loss
from raven.normalize import MinMax
from raven.policies.base import PolicyModel
from raven.policies.raven_abs.unet import EquivariantUnet1d

__all__ = ["RavenAbsModel"]


class RavenAbsModel(PolicyModel):
    """The RAVEN-abs network.

    Args:
        config: a :class:`raven.config.Config` with ``policy = "raven-abs"``: the ``model`` section as for RAVEN
            (backbone, feature type, encoder blocks, heads, horizon, data description), ``flow`` for flow matching
            and the loss weights, ``raven_abs`` for the U-Net.
    """

    def __init__(self, config: Any) -> None:
        super().__init__()
        mc, fc, ac = config.model, config.flow, config.raven_abs
        if not mc.cameras or not mc.robots:
            raise ValueError("config: model.cameras and model.robots must be set (train.py fills them from the dataset)")
        if not 1 <= mc.n_action_steps <= mc.horizon:
            raise ValueError(f"config: model.n_action_steps must be in [1, horizon={mc.horizon}], got {mc.n_action_steps}")
        depth = 2 ** (len(ac.unet_dims) - 1)
        if mc.horizon % depth:
            raise ValueError(f"config: model.horizon {mc.horizon} must be divisible by {depth} (raven_abs.unet_dims "
                             f"has {len(ac.unet_dims)} levels)")
        self.config = config
        self.robots = list(mc.robots)
        self.horizon = int(mc.horizon)
        self.feature_type = FeatureType.parse(mc.feature_type)
        ft = self.feature_type
        if ft.points < 1:
            raise ValueError(f"config: model.feature_type needs point channels for the offset, got {mc.feature_type!r}")
        if ft.irreps:
            raise ValueError(f"config: model.feature_type: RAVEN-abs pools scalars, vectors and points only, got {mc.feature_type!r}")
        backbone = build_backbone(mc.backbone_widths, mc.backbone_blocks, mc.pretrained_backbone)
        self.encoder = RavenEncoder(
            cameras=mc.cameras, camera_models=mc.camera_models, robots=mc.robots, gripper_dims=mc.gripper_dims,
            feature_type=ft, backbone=backbone, n_obs_steps=mc.n_obs_steps, num_blocks=mc.encoder_blocks,
            block=mc.block_config(),
        )
        self.pool = GlobalPool(ft, return_parts=True)
        self.time_embedding = SinusoidalTimeEmbedding(mc.time_embedding_dim, mc.time_embedding_scale)
        A = len(self.robots)
        self.unet = EquivariantUnet1d(
            scalars=A, vectors=3 * A, cond_scalars=ft.scalars + mc.time_embedding_dim,
            cond_vectors=ft.vectors + ft.points, dims=ac.unet_dims, kernel=ac.kernel_size, groups=ac.n_groups,
        )
        self.flow = FlowMatching(fc.num_steps, fc.schedule, fc.exp_scale, fc.noise_scale)
        self.gripper_state = nn.ModuleList([MinMax(int(g)) for g in mc.gripper_dims])
        self.gripper_action = nn.ModuleList([MinMax(1) for _ in self.robots])
        #: isotropic scale of the positions relative to the offset (one number: a per-axis one is not equivariant)
        self.register_buffer("position_scale", torch.ones(()))
        weights = action_loss_weights(fc.translation_weight, fc.rotation_weight, fc.gripper_weight)
        self.register_buffer("loss_weights", weights, persistent=False)

    @property
    def dtype(self) -> torch.dtype:
        return self.unet.out_s.weight.dtype

    # -- conditioning ------------------------------------------------------------------------------
    def condition(self, obs: Mapping[str, Any]) -> tuple[Tensor, Tensor, Tensor]:
        """Observation history -> (pooled scalars ``(B, s)``, condition vectors ``(B, v + p, 3)``, offset ``(B, 3)``)."""
        states = [self.gripper_state[a].normalize(obs["robots"][r]["gripper"].to(self.dtype)) for a, r in enumerate(self.robots)]
        tokens = self.encoder(obs, states)
        parts = self.pool(tokens)
        offset = parts.points.mean(dim=-2)  # (B, 3): a point, moves with the world
        vectors = torch.cat([parts.vectors, parts.points - offset[:, None]], dim=-2)
        return parts.scalars, vectors, offset

    def velocity(self, x: Tensor, t: Tensor, scalars: Tensor, vectors: Tensor) -> Tensor:
        """Velocity ``(B, A, Ta, 10)`` of normalized targets ``x (B, A, Ta, 10)`` at flow times ``t (B,)``."""
        B, A, T, _ = x.shape
        vec = x[..., :9].reshape(B, A, T, 3, 3).permute(0, 1, 3, 4, 2).reshape(B, 3 * A, 3, T)  # (pos, c1, c2) per arm
        sca = x[..., 9]  # (B, A, T): the gripper per arm
        cs = torch.cat([scalars, self.time_embedding(t).to(scalars.dtype)], -1)
        out_s, out_v = self.unet(sca, vec, cs, vectors)
        out_v = out_v.reshape(B, A, 3, 3, T).permute(0, 1, 4, 2, 3).reshape(B, A, T, 9)
        return torch.cat([out_v, out_s[..., None]], -1)

    # -- targets -----------------------------------------------------------------------------------
    def target_vectors(self, action: Mapping[str, Any]) -> Tensor:
        """Absolute targets ``(B, A, Ta, 10)`` (world position, 6D rotation, gripper), not normalized."""
        return torch.stack([absolute_to_vectors(action[r]["target_pos"].to(self.dtype), action[r]["target_quat_wxyz"].to(self.dtype),
                                                action[r]["gripper"].to(self.dtype)) for r in self.robots], 1)

    def normalize(self, x: Tensor, offset: Tensor) -> Tensor:
        """World targets ``(B, A, Ta, 10)`` -> the flow's data: positions relative to ``offset`` times the scale."""
        pos = (x[..., TRANSLATION] - offset[:, None, None]) * self.position_scale.to(x.dtype)
        grip = torch.stack([self.gripper_action[a].normalize(x[:, a, :, GRIPPER]) for a in range(len(self.robots))], 1)
        return torch.cat([pos, x[..., ROTATION], grip], -1)

    def unnormalize(self, y: Tensor, offset: Tensor) -> Tensor:
        pos = y[..., TRANSLATION] / self.position_scale.to(y.dtype) + offset[:, None, None]
        grip = torch.stack([self.gripper_action[a].unnormalize(y[:, a, :, GRIPPER]) for a in range(len(self.robots))], 1)
        return torch.cat([pos, y[..., ROTATION], grip], -1)

    def noise_shape(self, batch_size: int) -> tuple[int, int, int, int]:
        return (batch_size, len(self.robots), self.horizon, ACTION_DIM)

    # -- PolicyModel -------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Flow-matching loss on the normalized absolute targets, weighted 10 / 10 / 1 like RAVEN's."""
        obs = batch["obs"]
        scalars, vectors, offset = self.condition(obs)
        x1 = self.normalize(self.target_vectors(batch["action"]), offset)
        x_t, t, target = self.flow.training_pair(x1, generator=generator)
        err = (self.velocity(x_t, t, scalars, vectors) - target) ** 2
        mask = self.config.flow.mask_padded_actions and "action_is_pad" in batch
        return weighted_action_loss(err, self.loss_weights, ~batch["action_is_pad"] if mask else None)

    @torch.no_grad()
    def fit_statistics(self, dataset: Any, *, max_samples: int = 4096, seed: int = 0) -> None:
        """The isotropic position scale: one over the RMS distance of the targets from the end effector at ``t``
        (a stand-in for the learned offset, which does not exist before training); min-max of the gripper command
        and of the gripper state per arm, over every step."""
        low = dataset.low_dim_arrays()
        lengths = np.asarray(dataset.episode_lengths, dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        starts = np.concatenate([np.arange(T) + o for T, o in zip(lengths, offsets)])
        ends = np.concatenate([np.full(T, o + T - 1) for T, o in zip(lengths, offsets)])
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(starts), size=min(max_samples, len(starts)), replace=False) if max_samples > 0 else np.arange(len(starts))
        idx = np.minimum(starts[pick][:, None] + np.arange(self.horizon)[None], ends[pick][:, None])
        sq = []
        for a, r in enumerate(self.robots):
            rob, act = low["robots"][r], low["actions"][r]
            d = np.asarray(act["target_pos"])[idx] - np.asarray(rob["eef_pos"])[starts[pick]][:, None]
            sq.append((d ** 2).sum(-1).ravel())
            self.gripper_action[a].fit(torch.as_tensor(np.asarray(act["gripper"]), dtype=torch.float64).reshape(-1, 1))
            grip = torch.as_tensor(np.asarray(rob["gripper"]), dtype=torch.float64)
            self.gripper_state[a].fit(grip.reshape(-1, grip.shape[-1]))
        rms = float(np.sqrt(np.concatenate(sq).mean()))
        self.position_scale.fill_(1.0 / max(rms, 1e-3))

    def noise_to_world(self, noise: Tensor, obs: Mapping[str, Any]) -> Tensor:
        """Start noise ``(B, A, Ta, 10)`` in each arm's current end-effector frame -> the world frame: the
        position part and both 6D columns rotated by the end effector's rotation at the last history step."""
        shape = self.noise_shape(noise.shape[0])
        if tuple(noise.shape) != shape:
            raise ValueError(f"noise: expected shape {shape}, got {tuple(noise.shape)}")
        quats = torch.stack([obs["robots"][r]["eef_quat_wxyz"][:, -1] for r in self.robots], 1)  # (B, A, 4)
        R = quat_wxyz_to_matrix(quats.to(device=noise.device, dtype=noise.dtype))[:, :, None]  # (B, A, 1, 3, 3)
        parts = [(R @ noise[..., k:k + 3, None])[..., 0] for k in (0, 3, 6)]
        return torch.cat([*parts, noise[..., 9:]], -1)

    @torch.no_grad()  # not inference_mode: torch.compile cannot trace input views under it
    def sample(self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
        """World-frame targets ``(B, A, Ta, 10)`` (position, unprojected 6D rotation, gripper); ``noise`` (or the
        drawn one) is in the end effectors' frames (:meth:`noise_to_world`)."""
        scalars, vectors, offset = self.condition(obs)
        if noise is None:
            noise = self.flow.draw_noise(self.noise_shape(offset.shape[0]), generator=generator, dtype=self.dtype,
                                         device=offset.device)
        noise = self.noise_to_world(noise.to(device=offset.device, dtype=self.dtype), obs)
        y = self.flow.sample(lambda x, t: self.velocity(x, t, scalars, vectors), noise=noise)
        return self.unnormalize(y, offset)

    @torch.no_grad()  # not inference_mode: torch.compile cannot trace input views under it
    def predict_absolute(
        self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """``{arm: {"target_pos" (B, Ta, 3), "target_quat_wxyz" (B, Ta, 4), "gripper" (B, Ta, 1)}}``; ``noise`` is a
        fixed ``x0`` of :meth:`noise_shape` in the end effectors' frames (the same in every world frame)."""
        x = self.sample(obs, noise, generator)
        out = {}
        for a, r in enumerate(self.robots):
            out[r] = {"target_pos": x[:, a, :, TRANSLATION],
                      "target_quat_wxyz": matrix_to_quat_wxyz(rot6d_to_matrix(x[:, a, :, ROTATION])),
                      "gripper": x[:, a, :, GRIPPER]}
        return out
