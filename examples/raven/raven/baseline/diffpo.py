"""A Diffusion-Policy-style baseline (Chi et al., 2023), trained and evaluated through the same scripts as RAVEN.

What it shares with RAVEN: the ResNet-18 (GroupNorm, no max-pool) backbone, the data and its crops, the
horizon (16) and the executed steps (8). What it does not: geometry. Each camera's feature map is
average-pooled into one vector, concatenated with the world-frame proprioception (end-effector position,
quaternion, gripper) of both observation steps, and conditions a 1D temporal U-Net (FiLM) that denoises an
*absolute* action trajectory (position, 6D rotation, gripper) with a DDPM schedule from ``diffusers``
(100 steps, ``squaredcos_cap_v2``, epsilon prediction: Diffusion Policy's defaults).

Nothing here is equivariant, and no test claims it is.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from geotok.groups import matrix_to_quat_wxyz, matrix_to_rot6d, quat_wxyz_to_matrix, rot6d_to_matrix
from raven.backbone import build_backbone
from raven.config import DiffPoConfig
from raven.baseline.unet1d import ConditionalUnet1D
from raven.normalize import MinMax

__all__ = ["DiffPoConfig", "DiffusionPolicyModel", "fit_diffpo_normalizer"]

ACTION_DIM = 10  # position 3 + 6D rotation 6 + gripper 1, per arm


def _make_scheduler(dc: DiffPoConfig):
    from diffusers import DDPMScheduler

    return DDPMScheduler(
        num_train_timesteps=dc.num_train_timesteps,
        beta_schedule=dc.beta_schedule,
        prediction_type=dc.prediction_type,
        clip_sample=True,
        variance_type="fixed_small",
    )


class DiffusionPolicyModel(nn.Module):
    """The baseline network, with the same training/inference interface as :class:`raven.model.RavenModel`.

    Args:
        config: a :class:`raven.config.Config` (its ``model`` section gives cameras, robots, backbone, horizon).
        diffpo: the baseline's own settings (default: ``config.diffpo``).
    """

    def __init__(self, config: Any, diffpo: DiffPoConfig | None = None) -> None:
        super().__init__()
        mc = config.model
        if not mc.cameras or not mc.robots:
            raise ValueError("config: model.cameras and model.robots must be set (train.py fills them from the dataset)")
        self.config = config
        self.diffpo = dc = diffpo or getattr(config, "diffpo", None) or DiffPoConfig()
        self.cameras, self.robots = list(mc.cameras), list(mc.robots)
        self.horizon, self.n_obs_steps = mc.horizon, mc.n_obs_steps
        n_backbones = 1 if dc.share_backbone else len(self.cameras)
        self.backbones = nn.ModuleList(
            [build_backbone(mc.backbone_widths, mc.backbone_blocks, mc.pretrained_backbone, mc.backbone_strides)
             for _ in range(n_backbones)]
        )
        self.low_dim_size = sum(3 + 4 + g for g in mc.gripper_dims)
        cond_dim = mc.n_obs_steps * (len(self.cameras) * self.backbones[0].out_channels + self.low_dim_size)
        self.action_size = ACTION_DIM * len(self.robots)
        self.unet = ConditionalUnet1D(
            self.action_size,
            cond_dim,
            diffusion_step_embed_dim=dc.diffusion_step_embed_dim,
            down_dims=dc.down_dims,
            kernel_size=dc.kernel_size,
            n_groups=dc.n_groups,
            cond_predict_scale=dc.cond_predict_scale,
        )
        self.obs_normalizer = MinMax(self.low_dim_size)
        self.action_normalizer = MinMax(self.action_size)
        self.scheduler = _make_scheduler(dc)

    @property
    def dtype(self) -> torch.dtype:
        return self.unet.final[-1].weight.dtype

    # -- features ----------------------------------------------------------------------------------
    def low_dim(self, robots: Mapping[str, Any]) -> Tensor:
        """World-frame proprioception ``(..., low_dim_size)``: eef position, quaternion (wxyz), gripper per arm."""
        parts = []
        for r in self.robots:
            rob = robots[r]
            parts += [rob["eef_pos"], rob["eef_quat_wxyz"], rob["gripper"]]
        return torch.cat([p.to(self.dtype) for p in parts], dim=-1)

    def condition(self, obs: Mapping[str, Any]) -> Tensor:
        """Observation history -> conditioning vector ``(B, cond_dim)``."""
        feats = []
        for c, name in enumerate(self.cameras):
            rgb = obs["cameras"][name]["rgb"]  # (B, To, 3, h, w)
            B, To = rgb.shape[:2]
            backbone = self.backbones[0 if self.diffpo.share_backbone else c]
            fmap = backbone(rgb.reshape(B * To, *rgb.shape[2:]))
            feats.append(fmap.mean(dim=(-2, -1)).reshape(B, To, -1))
        low = self.obs_normalizer.normalize(self.low_dim(obs["robots"]))
        return torch.cat(feats + [low], dim=-1).flatten(1)

    def absolute_actions(self, action: Mapping[str, Any]) -> Tensor:
        """Action dict -> ``(B, Ta, A * 10)``: position, 6D rotation of the target, gripper per arm."""
        parts = []
        for r in self.robots:
            act = action[r]
            q = act["target_quat_wxyz"].to(self.dtype)
            rot = quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))
            parts += [act["target_pos"].to(self.dtype), matrix_to_rot6d(rot), act["gripper"].to(self.dtype)]
        return torch.cat(parts, dim=-1)

    # -- training ----------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """Epsilon-prediction DDPM loss; also reports the per-part errors under RAVEN's metric names."""
        obs = batch["obs"]
        x0 = self.action_normalizer.normalize(self.absolute_actions(batch["action"]))
        cond = self.condition(obs)
        noise = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=x0.device) if generator else torch.randn_like(x0)
        t = torch.randint(0, self.scheduler.config.num_train_timesteps, (x0.shape[0],), device=x0.device)
        noisy = self.scheduler.add_noise(x0, noise, t)
        pred = self.unet(noisy, t, cond)
        target = noise if self.diffpo.prediction_type == "epsilon" else x0
        err = ((pred - target) ** 2).mean(dim=(0, 1)).reshape(len(self.robots), ACTION_DIM)
        return {
            "loss": err.mean(),
            "loss_translation": err[:, 0:3].mean(),
            "loss_rotation": err[:, 3:9].mean(),
            "loss_gripper": err[:, 9:10].mean(),
        }

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        return self.compute_loss(batch)

    # -- inference ---------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_absolute(
        self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """Absolute targets per arm: ``{arm: {"target_pos" (B, Ta, 3), "target_quat_wxyz" (B, Ta, 4), "gripper" (B, Ta, 1)}}``."""
        cond = self.condition(obs)
        B = cond.shape[0]
        shape = (B, self.horizon, self.action_size)
        if noise is not None:
            x = noise.to(device=cond.device, dtype=cond.dtype).reshape(shape)
        else:
            x = torch.randn(shape, generator=generator, device=cond.device, dtype=cond.dtype)
        scheduler = _make_scheduler(self.diffpo)  # a fresh copy: step() keeps internal state
        scheduler.set_timesteps(self.diffpo.num_inference_steps)
        for t in scheduler.timesteps:
            out = self.unet(x, t.to(cond.device).expand(B), cond)
            x = scheduler.step(out, t, x, generator=generator).prev_sample
        actions = self.action_normalizer.unnormalize(x).reshape(B, self.horizon, len(self.robots), ACTION_DIM)
        result = {}
        for a, r in enumerate(self.robots):
            part = actions[:, :, a]
            result[r] = {
                "target_pos": part[..., 0:3],
                "target_quat_wxyz": matrix_to_quat_wxyz(rot6d_to_matrix(part[..., 3:9])),
                "gripper": part[..., 9:10],
            }
        return result


@torch.no_grad()
def fit_diffpo_normalizer(model: DiffusionPolicyModel, dataset: Any, **_: Any) -> None:
    """Min-max statistics of the proprioception and of the absolute actions, from every step of the dataset."""
    low = dataset.low_dim_arrays()
    obs_parts, act_parts = [], []
    for r in model.robots:
        rob, act = low["robots"][r], low["actions"][r]
        obs_parts += [rob["eef_pos"], rob["eef_quat_wxyz"], rob["gripper"]]
        q = torch.as_tensor(np.asarray(act["target_quat_wxyz"]), dtype=torch.float64)
        rot = quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))
        act_parts += [np.asarray(act["target_pos"]), matrix_to_rot6d(rot).numpy(), np.asarray(act["gripper"])]
    model.obs_normalizer.fit(torch.as_tensor(np.concatenate(obs_parts, axis=-1)))
    actions = torch.as_tensor(np.concatenate(act_parts, axis=-1))
    model.action_normalizer.fit(actions)
    # 6D rotation entries already lie in [-1, 1]: keep them as they are (Diffusion Policy does the same)
    for a in range(len(model.robots)):
        sl = slice(a * ACTION_DIM + 3, a * ACTION_DIM + 9)
        model.action_normalizer.centre[sl] = 0.0
        model.action_normalizer.scale[sl] = 1.0
