"""EquiDiffPoModel: the C_N-equivariant observation encoder and U-Net denoiser behind RAVEN's policy interface.

Training (:meth:`EquiDiffPoModel.compute_loss`): the batch's absolute targets become action steps in the chosen
action space (absolute world-frame targets, or world-frame offsets from the current end effector), normalized
so that the normalization commutes with rotations about the world vertical axis (one xy scale, centred on one
rotation centre), and changed to escnn's field layout (:mod:`raven.policies.equidiffpo.layout`); DDPM noise is
added and the denoiser regresses it (epsilon prediction, Diffusion Policy's schedule), conditioned on the encoded
observation history (:mod:`raven.policies.equidiffpo.encoder`).

Inference (:meth:`EquiDiffPoModel.predict_absolute`): DDPM sampling from Gaussian noise in the field layout,
back to natural layout, unnormalized, and to absolute targets per arm.

Symmetry: with the agent-view camera looking straight down along the world vertical axis through the
rotation centre (the midpoint of the end-effector xy range, see :meth:`fit_statistics`), rotating the whole
scene by ``g`` in C_N rotates the agent-view image about its centre; the network's denoiser output then
transforms by ``g`` (exactly for the rot90 subgroup, approximately for the other elements, which do not map
the pixel grid onto itself). A camera at any other angle sees a rotation of the scene as a non-rigid image
warp, for which the encoder has no symmetry (see the documentation page).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from geotok.groups import matrix_to_quat_wxyz, matrix_to_rot6d, project_to_so3, quat_wxyz_to_matrix, rot6d_to_matrix
from raven.backbone import build_backbone
from raven.normalize import MinMax

from raven.policies.base import PolicyModel
from raven.policies.equidiffpo.config import EquiDiffPoConfig
from raven.policies.equidiffpo.denoiser import EquivariantConditionalUnet1D
from raven.policies.equidiffpo.encoder import EquivariantImageEncoder
from raven.policies.equidiffpo.layout import absolute_layout, cyclic_gspace, proprio_features, proprio_field_type, relative_layout

__all__ = ["EquiDiffPoModel"]

_EPS = 1e-4


def _make_scheduler(ec: EquiDiffPoConfig):
    from diffusers import DDPMScheduler

    return DDPMScheduler(
        num_train_timesteps=ec.num_train_timesteps,
        beta_schedule=ec.beta_schedule,
        prediction_type="epsilon",
        clip_sample=True,
        variance_type="fixed_small",
    )


def check_observation(obs: Mapping[str, Any], cameras: list[str], robots: list[str]) -> None:
    """Raise ``ValueError`` when a camera or an arm the model was built for is missing from a batch's ``obs``."""
    if not isinstance(obs, Mapping) or "cameras" not in obs or "robots" not in obs:
        raise ValueError("obs: expected a dict with 'cameras' and 'robots' (the RAVEN batch layout)")
    missing = [c for c in cameras if c not in obs["cameras"]]
    if missing:
        raise ValueError(f"obs: cameras {missing} missing; the model was built for {cameras}")
    missing = [r for r in robots if r not in obs["robots"]]
    if missing:
        raise ValueError(f"obs: robots {missing} missing; the model was built for {robots}")


class EquiDiffPoModel(PolicyModel):
    """The EquiDiffPo network.

    Args:
        config: a :class:`raven.config.Config`; its ``model`` section describes the data (cameras, robots,
            gripper sizes, horizon, history, the eye-in-hand ResNet's widths), its ``equidiffpo`` section
            (:class:`~raven.policies.equidiffpo.config.EquiDiffPoConfig`) the network.
    """

    def __init__(self, config: Any) -> None:
        super().__init__()
        mc = config.model
        ec: EquiDiffPoConfig = getattr(config, "equidiffpo", None) or EquiDiffPoConfig()
        if not isinstance(ec, EquiDiffPoConfig):
            raise TypeError(f"config.equidiffpo: expected an EquiDiffPoConfig, got {type(ec).__name__}")
        ec.validate()
        if not mc.cameras or not mc.robots:
            raise ValueError("config: model.cameras and model.robots must be set (train.py fills them from the dataset)")
        if len(mc.gripper_dims) != len(mc.robots):
            raise ValueError(f"config.model.gripper_dims: expected one size per robot {list(mc.robots)}, got {mc.gripper_dims}")
        agent = ec.agentview_camera or mc.cameras[0]
        if agent not in mc.cameras:
            raise ValueError(f"config.equidiffpo.agentview_camera: expected one of {list(mc.cameras)}, got {agent!r}")
        self.config, self.equidiffpo = config, ec
        self.cameras, self.robots = list(mc.cameras), list(mc.robots)
        self.gripper_dims = [int(g) for g in mc.gripper_dims]
        self.agentview = agent
        self.other_cameras = [c for c in self.cameras if c != agent]
        self.horizon, self.n_obs_steps = int(mc.horizon), int(mc.n_obs_steps)
        self.layout = absolute_layout() if ec.action_space == "absolute" else relative_layout()
        self.gspace = cyclic_gspace(ec.order)
        self.order = ec.order

        # observation encoder
        self.image_encoder = EquivariantImageEncoder(ec.order, ec.enc_n_hidden, ec.enc_blocks)
        self.backbones = nn.ModuleList(
            [build_backbone(mc.backbone_widths, mc.backbone_blocks, mc.pretrained_backbone) for _ in self.other_cameras]
        )
        from escnn import nn as enn

        rep = self.gspace.regular_repr
        n_inv = sum(b.out_channels for b in self.backbones)
        fuse_in = (
            enn.FieldType(self.gspace, ec.enc_n_hidden * [rep] + n_inv * [self.gspace.trivial_repr])
            + proprio_field_type(self.gspace, self.gripper_dims)
        )
        self.fuse_in_type = fuse_in
        self.fuse = enn.Linear(fuse_in, enn.FieldType(self.gspace, ec.enc_n_hidden * [rep]), recompute=True)
        # denoiser
        self.action_type = self.layout.field_type(self.gspace, len(self.robots))
        self.denoiser = EquivariantConditionalUnet1D(
            self.gspace,
            self.action_type,
            cond_fields=ec.enc_n_hidden * self.n_obs_steps,
            act_emb_dim=ec.act_emb_dim,
            diffusion_step_embed_dim=ec.diffusion_step_embed_dim,
            down_dims=ec.down_dims,
            kernel_size=ec.kernel_size,
            n_groups=ec.n_groups,
            cond_predict_scale=ec.cond_predict_scale,
        )
        # normalization: one rotation centre and one xy scale keep the maps commuting with C_N
        A = len(self.robots)
        self.register_buffer("centre", torch.zeros(3))  # rotation centre (xy) and z centre of positions
        self.register_buffer("position_scale", torch.ones(3))  # x, y (equal), z
        self.register_buffer("offset_scale", torch.ones(3))  # relative translation offsets: x, y (equal), z
        self.gripper_state = nn.ModuleList([MinMax(g) for g in self.gripper_dims])
        self.gripper_action = nn.ModuleList([MinMax(1) for _ in range(A)])
        self.scheduler = _make_scheduler(ec)
        self.train(True)  # a fresh escnn convolution holds a cached filter buffer; drop it (see train())

    def train(self, mode: bool = True) -> "EquiDiffPoModel":
        """Set the training mode; escnn's layers stay in theirs.

        In eval mode escnn caches each layer's expanded filter as a *buffer*, which changes the keys of the state dict
        (an EMA copy in eval mode and the trained model would disagree, and so would checkpoints saved in either
        mode). None of the escnn layers here (convolutions, linear maps, ReLUs) computes anything different in eval
        mode, so they keep expanding their filters at every call instead.
        """
        from escnn.nn import EquivariantModule

        super().train(mode)
        for module in self.modules():
            if isinstance(module, EquivariantModule):
                module.train(True)
        return self

    @property
    def dtype(self) -> torch.dtype:
        return self.centre.dtype

    @property
    def action_size(self) -> int:
        return self.layout.natural_dim * len(self.robots)

    # -- observations --------------------------------------------------------------------------------
    def normalize_position(self, p: Tensor) -> Tensor:
        return (p - self.centre.to(p.dtype)) * self.position_scale.to(p.dtype)

    def unnormalize_position(self, p: Tensor) -> Tensor:
        return p / self.position_scale.to(p.dtype) + self.centre.to(p.dtype)

    def eef(self, robots: Mapping[str, Any], arm: str) -> tuple[Tensor, Tensor]:
        """``(position (..., 3), rotation (..., 3, 3))`` of an arm's end effector, in the model's dtype."""
        rob = robots[arm]
        q = rob["eef_quat_wxyz"].to(self.dtype)
        return rob["eef_pos"].to(self.dtype), quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))

    def condition(self, obs: Mapping[str, Any]) -> Tensor:
        """Observation history -> conditioning ``(B, To * enc_n_hidden * N)``: ``To * enc_n_hidden`` regular fields."""
        from escnn import nn as enn

        check_observation(obs, self.cameras, self.robots)
        rgb = obs["cameras"][self.agentview]["rgb"]
        if rgb.ndim != 5 or rgb.shape[1] != self.n_obs_steps:
            raise ValueError(
                f"obs['cameras'][{self.agentview!r}]['rgb']: expected (B, {self.n_obs_steps}, 3, h, w), got {tuple(rgb.shape)}"
            )
        B, To = rgb.shape[:2]
        parts = [self.image_encoder(rgb.reshape(B * To, *rgb.shape[2:]))]
        for cam, backbone in zip(self.other_cameras, self.backbones):
            img = obs["cameras"][cam]["rgb"]
            parts.append(backbone(img.reshape(B * To, *img.shape[2:])).mean(dim=(-2, -1)).to(self.dtype))
        for a, arm in enumerate(self.robots):
            p, R = self.eef(obs["robots"], arm)
            grip = self.gripper_state[a].normalize(obs["robots"][arm]["gripper"].to(self.dtype))
            parts.append(proprio_features(self.normalize_position(p), R, grip).reshape(B * To, -1))
        fused = self.fuse(enn.GeometricTensor(torch.cat(parts, -1), self.fuse_in_type)).tensor
        return fused.reshape(B, -1)

    # -- actions -------------------------------------------------------------------------------------
    def natural_actions(self, obs: Mapping[str, Any], action: Mapping[str, Any]) -> Tensor:
        """Absolute targets -> normalized actions in the natural layout ``(B, Ta, A, natural_dim)``."""
        out = []
        for a, arm in enumerate(self.robots):
            act = action[arm]
            q = act["target_quat_wxyz"].to(self.dtype)
            R = quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))
            pos = act["target_pos"].to(self.dtype)
            grip = self.gripper_action[a].normalize(act["gripper"].to(self.dtype))
            if self.layout.name == "absolute":
                out.append(torch.cat([self.normalize_position(pos), matrix_to_rot6d(R), grip], -1))
            else:
                p_t, R_t = self.eef(obs["robots"], arm)
                p_t, R_t = p_t[:, -1:], R_t[:, -1:]
                dp = (pos - p_t) * self.offset_scale.to(pos.dtype)
                dR = R @ R_t.transpose(-1, -2)
                out.append(torch.cat([dp, dR.flatten(-2), grip], -1))
        return torch.stack(out, 2)

    def to_fields(self, natural: Tensor) -> Tensor:
        """``(B, Ta, A, natural_dim)`` -> ``(B, Ta, A * natural_dim)`` in the denoiser's field layout."""
        return self.layout.to_fields(natural).flatten(2)

    def from_fields(self, fields: Tensor) -> Tensor:
        B, T = fields.shape[:2]
        return self.layout.from_fields(fields.reshape(B, T, len(self.robots), self.layout.natural_dim))

    def absolute_targets(self, obs: Mapping[str, Any], natural: Tensor) -> dict[str, dict[str, Tensor]]:
        """Normalized natural actions ``(B, Ta, A, natural_dim)`` -> absolute targets per arm."""
        result = {}
        for a, arm in enumerate(self.robots):
            x = natural[:, :, a]
            grip = self.gripper_action[a].unnormalize(x[..., -1:])
            if self.layout.name == "absolute":
                pos, R = self.unnormalize_position(x[..., 0:3]), rot6d_to_matrix(x[..., 3:9])
            else:
                p_t, R_t = self.eef(obs["robots"], arm)
                p_t, R_t = p_t[:, -1:], R_t[:, -1:]
                pos = p_t + x[..., 0:3] / self.offset_scale.to(x.dtype)
                R = project_to_so3(x[..., 3:12].reshape(*x.shape[:-1], 3, 3)) @ R_t
            result[arm] = {"target_pos": pos, "target_quat_wxyz": matrix_to_quat_wxyz(R), "gripper": grip}
        return result

    # -- training ------------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Epsilon-prediction DDPM loss, with the per-part errors under RAVEN's metric names."""
        obs = batch["obs"]
        x0 = self.to_fields(self.natural_actions(obs, batch["action"]))
        cond = self.condition(obs)
        if generator is not None:
            noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device)
            t = torch.randint(0, self.scheduler.config.num_train_timesteps, (x0.shape[0],), generator=generator, device=x0.device)
        else:
            noise = torch.randn_like(x0)
            t = torch.randint(0, self.scheduler.config.num_train_timesteps, (x0.shape[0],), device=x0.device)
        pred = self.denoiser(self.scheduler.add_noise(x0, noise, t), t, cond)
        # the basis is orthogonal: the error per natural entry has the same total as per field
        err = (self.from_fields(pred - noise) ** 2).mean(dim=(0, 1))  # (A, natural_dim)
        n = self.layout.natural_dim
        return {
            "loss": err.mean(),
            "loss_translation": err[:, 0:3].mean(),
            "loss_rotation": err[:, 3 : n - 1].mean(),
            "loss_gripper": err[:, n - 1 :].mean(),
        }

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        return self.compute_loss(batch)

    # -- inference -----------------------------------------------------------------------------------
    def noise_shape(self, batch_size: int) -> tuple[int, int, int]:
        """Shape of the initial noise: ``(B, Ta, A * natural_dim)``, field layout."""
        return (batch_size, self.horizon, self.action_size)

    @torch.no_grad()
    def predict_absolute(
        self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """Absolute targets per arm: ``{arm: {"target_pos" (B, Ta, 3), "target_quat_wxyz" (B, Ta, 4), "gripper" (B, Ta, 1)}}``."""
        cond = self.condition(obs)
        shape = self.noise_shape(cond.shape[0])
        if noise is not None:
            if noise.numel() != int(np.prod(shape)):
                raise ValueError(f"noise: expected {shape}, got {tuple(noise.shape)}")
            x = noise.to(device=cond.device, dtype=cond.dtype).reshape(shape)
        else:
            x = torch.randn(shape, generator=generator, device=cond.device, dtype=cond.dtype)
        scheduler = _make_scheduler(self.equidiffpo)  # a fresh copy: step() keeps internal state
        scheduler.set_timesteps(self.equidiffpo.num_inference_steps)
        for t in scheduler.timesteps:
            out = self.denoiser(x, t.to(cond.device).expand(shape[0]), cond)
            x = scheduler.step(out, t, x, generator=generator).prev_sample
        return self.absolute_targets(obs, self.from_fields(x))

    # -- statistics ----------------------------------------------------------------------------------
    @torch.no_grad()
    def fit_statistics(self, dataset: Any, *, max_samples: int = 0, seed: int = 0) -> None:
        """Fit the normalization from every step of ``dataset`` (a :class:`raven.data.SequenceDataset`).

        Positions (observed and, for absolute actions, targets): centre = midpoint of the xy and z ranges over all
        arms, one scale for x and y mapping the larger xy half-range to 1, one for z. Relative offsets
        ``p_{t+k} - p_t`` (``k < Ta``, within episodes): the largest |offset| in xy and in z map to 1, no centre.
        Gripper states and commands: min-max to [-1, 1] per arm. ``max_samples``/``seed`` are unused (all steps
        are read; they are cheap).
        """
        del max_samples, seed
        low = dataset.low_dim_arrays()
        pos = [np.asarray(low["robots"][r]["eef_pos"]) for r in self.robots]
        if self.layout.name == "absolute":
            pos += [np.asarray(low["actions"][r]["target_pos"]) for r in self.robots]
        pos = torch.as_tensor(np.concatenate(pos, 0), dtype=torch.float64)
        lo, hi = pos.min(0).values, pos.max(0).values
        half = (hi - lo) / 2
        self.centre.copy_((lo + hi) / 2)
        xy = max(float(half[:2].max()), _EPS)
        self.position_scale.copy_(torch.tensor([1 / xy, 1 / xy, 1 / max(float(half[2]), _EPS)]))
        if self.layout.name == "relative":
            big = np.zeros(3)
            for _, ep in dataset.iter_low_dim():
                for r in self.robots:
                    p, target = ep["robots"][r]["eef_pos"], ep["actions"][r]["target_pos"]
                    T = p.shape[0]
                    for k in range(min(self.horizon, T)):
                        d = np.abs(target[k:] - p[: T - k])
                        big = np.maximum(big, d.max(0))
            sxy = 1 / max(float(big[:2].max()), _EPS)
            self.offset_scale.copy_(torch.tensor([sxy, sxy, 1 / max(float(big[2]), _EPS)]))
        for a, r in enumerate(self.robots):
            self.gripper_state[a].fit(torch.as_tensor(np.asarray(low["robots"][r]["gripper"])))
            self.gripper_action[a].fit(torch.as_tensor(np.asarray(low["actions"][r]["gripper"])))
