"""ACTModel: Action Chunking with Transformers (Zhao et al., 2023) behind RAVEN's policy interface.

Per sample (one observation step, the current one):

- every camera goes through a ResNet (the shared ``model`` section's backbone: GroupNorm, no max-pool; 5 x 5 cells
  for a 76 x 76 crop), a 1x1 convolution to ``hidden_dim`` and gets a 2D sine position embedding plus a learned
  embedding of its camera: ``cells`` tokens per camera;
- the proprioception (end-effector position, 6D rotation, gripper state per arm, standardised) is one token;
- **CVAE encoder** (training only): a transformer encoder over ``[CLS, proprioception, the Ta target actions]``
  (1D sine positions); the CLS output gives the mean and log-variance of ``z`` (``latent_dim``), sampled by the
  reparameterisation trick. At inference ``z = 0`` (the prior's mean), as in ACT;
- **policy**: a transformer encoder over ``[z, proprioception, image tokens]``, a transformer decoder with ``Ta``
  learned queries, and a linear head to the absolute targets (position, 6D rotation, gripper per arm,
  standardised).

Loss: L1 between predicted and target actions over the non-padded steps, plus ``kl_weight`` times the KL divergence
of ``q(z | actions, proprioception)`` from ``N(0, I)`` (summed over latent dimensions, averaged over the batch).

Differences from the released code, kept small: the backbone is RAVEN's (GroupNorm instead of frozen BatchNorm,
stride 16), positions are added once at the input instead of at every attention layer, each camera's cells get a
learned camera embedding (ACT concatenates the cameras' feature maps side by side), and the targets are absolute
end-effector poses (position, 6D rotation) instead of joint positions. Nothing here is equivariant.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from geotok.groups import matrix_to_quat_wxyz, matrix_to_rot6d, quat_wxyz_to_matrix, rot6d_to_matrix
from raven.backbone import build_backbone
from raven.policies.act.config import ACTConfig
from raven.policies.base import PolicyModel

__all__ = ["ACTModel", "Standardizer", "sine_positions_1d", "sine_positions_2d"]

ACTION_DIM = 10  # position 3 + 6D rotation 6 + gripper 1, per arm


def sine_positions_1d(n: int, dim: int, dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """Transformer sinusoids ``(n, dim)`` for positions ``0 .. n-1``."""
    pos = torch.arange(n, dtype=torch.float64, device=device)[:, None]
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, dim, 2, dtype=torch.float64, device=device) / dim)
    out = torch.zeros(n, dim, dtype=torch.float64, device=device)
    out[:, 0::2] = torch.sin(pos * freq)
    out[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return out.to(dtype)


def sine_positions_2d(h: int, w: int, dim: int, dtype: torch.dtype = torch.float32, device: Any = None) -> Tensor:
    """DETR-style 2D sinusoids ``(h * w, dim)``: half the channels encode the row, half the column (normalized to
    ``[0, 2 pi]``)."""
    half = dim // 2
    rows = torch.linspace(0, 2 * math.pi, h, dtype=torch.float64, device=device) if h > 1 else torch.zeros(1, dtype=torch.float64, device=device)
    cols = torch.linspace(0, 2 * math.pi, w, dtype=torch.float64, device=device) if w > 1 else torch.zeros(1, dtype=torch.float64, device=device)
    freq = 10000.0 ** (-torch.arange(0, half, 2, dtype=torch.float64, device=device) / half)

    def enc(x: Tensor) -> Tensor:
        a = x[:, None] * freq
        return torch.stack([a.sin(), a.cos()], -1).flatten(1)[:, :half]

    er, ec = enc(rows), enc(cols)
    grid = torch.cat([er[:, None, :].expand(h, w, half), ec[None, :, :].expand(h, w, half)], -1)
    return grid.reshape(h * w, dim).to(dtype)


class Standardizer(nn.Module):
    """``x -> (x - mean) / std`` per dimension (ACT's normalization; std clipped below at ``1e-2``).

    Buffers: ``mean (D,)``, ``std (D,)``.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, values: Tensor) -> None:
        """Statistics from samples ``(N, D)``."""
        if values.ndim != 2 or values.shape[1] != self.mean.shape[0] or values.shape[0] == 0:
            raise ValueError(f"values: expected (N > 0, {self.mean.shape[0]}), got {tuple(values.shape)}")
        self.mean.copy_(values.double().mean(0))
        self.std.copy_(values.double().std(0, unbiased=False).clamp_min(1e-2))

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def unnormalize(self, y: Tensor) -> Tensor:
        return y * self.std.to(y.dtype) + self.mean.to(y.dtype)


def _encoder(ac: ACTConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(ac.hidden_dim, ac.nheads, ac.dim_feedforward, ac.dropout, batch_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class ACTModel(PolicyModel):
    """The ACT network.

    Args:
        config: a :class:`raven.config.Config`: its ``model`` section describes the data (cameras, robots, gripper
            sizes, horizon = chunk size, the ResNet's widths), its ``act`` section
            (:class:`~raven.policies.act.config.ACTConfig`) the transformer and the CVAE.
    """

    def __init__(self, config: Any) -> None:
        super().__init__()
        mc = config.model
        ac: ACTConfig = getattr(config, "act", None) or ACTConfig()
        if not isinstance(ac, ACTConfig):
            raise TypeError(f"config.act: expected an ACTConfig, got {type(ac).__name__}")
        ac.validate()
        if not mc.cameras or not mc.robots:
            raise ValueError("config: model.cameras and model.robots must be set (train.py fills them from the dataset)")
        if len(mc.gripper_dims) != len(mc.robots):
            raise ValueError(f"config.model.gripper_dims: expected one size per robot {list(mc.robots)}, got {mc.gripper_dims}")
        self.config, self.act = config, ac
        self.cameras, self.robots = list(mc.cameras), list(mc.robots)
        self.horizon = int(mc.horizon)
        D = ac.hidden_dim
        self.backbones = nn.ModuleList(
            [build_backbone(mc.backbone_widths, mc.backbone_blocks, mc.pretrained_backbone) for _ in self.cameras]
        )
        self.input_proj = nn.ModuleList([nn.Conv2d(b.out_channels, D, 1) for b in self.backbones])
        self.camera_embed = nn.Parameter(torch.zeros(len(self.cameras), D))
        self.proprio_size = sum(3 + 6 + int(g) for g in mc.gripper_dims)
        self.action_size = ACTION_DIM * len(self.robots)
        self.proprio_proj = nn.Linear(self.proprio_size, D)
        # CVAE encoder
        self.cls_embed = nn.Parameter(torch.zeros(1, 1, D))
        self.cvae_proprio_proj = nn.Linear(self.proprio_size, D)
        self.cvae_action_proj = nn.Linear(self.action_size, D)
        self.cvae_encoder = _encoder(ac, ac.enc_layers)
        self.latent_head = nn.Linear(D, 2 * ac.latent_dim)
        # policy
        self.latent_proj = nn.Linear(ac.latent_dim, D)
        self.extra_pos = nn.Parameter(torch.zeros(2, D))  # learned positions of the latent and proprioception tokens
        self.encoder = _encoder(ac, ac.enc_layers)
        dec_layer = nn.TransformerDecoderLayer(D, ac.nheads, ac.dim_feedforward, ac.dropout, batch_first=True)
        self.decoder = nn.TransformerDecoder(dec_layer, ac.dec_layers, norm=nn.LayerNorm(D))
        self.query_embed = nn.Parameter(torch.randn(self.horizon, D) * 0.02)
        self.action_head = nn.Linear(D, self.action_size)
        self.proprio_norm = Standardizer(self.proprio_size)
        self.action_norm = Standardizer(self.action_size)
        nn.init.normal_(self.camera_embed, std=0.02)
        nn.init.normal_(self.cls_embed, std=0.02)
        nn.init.normal_(self.extra_pos, std=0.02)

    @property
    def dtype(self) -> torch.dtype:
        return self.action_head.weight.dtype

    # -- inputs ----------------------------------------------------------------------------------------
    def proprio(self, robots: Mapping[str, Any]) -> Tensor:
        """Standardised proprioception of the current (last) step ``(B, proprio_size)``."""
        missing = [r for r in self.robots if r not in robots]
        if missing:
            raise ValueError(f"obs: robots {missing} missing; the model was built for {self.robots}")
        parts = []
        for r in self.robots:
            rob = robots[r]
            q = rob["eef_quat_wxyz"][:, -1].to(self.dtype)
            R = quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))
            parts += [rob["eef_pos"][:, -1].to(self.dtype), matrix_to_rot6d(R), rob["gripper"][:, -1].to(self.dtype)]
        return self.proprio_norm.normalize(torch.cat(parts, -1))

    def absolute_actions(self, action: Mapping[str, Any]) -> Tensor:
        """Action dict -> standardised ``(B, Ta, A * 10)``: position, 6D rotation of the target, gripper per arm."""
        parts = []
        for r in self.robots:
            act = action[r]
            q = act["target_quat_wxyz"].to(self.dtype)
            R = quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))
            parts += [act["target_pos"].to(self.dtype), matrix_to_rot6d(R), act["gripper"].to(self.dtype)]
        return self.action_norm.normalize(torch.cat(parts, -1))

    def image_tokens(self, cameras: Mapping[str, Any]) -> Tensor:
        """``(B, cells, hidden_dim)``: every camera's feature-map cells with positions and camera embeddings."""
        missing = [c for c in self.cameras if c not in cameras]
        if missing:
            raise ValueError(f"obs: cameras {missing} missing; the model was built for {self.cameras}")
        tokens = []
        for c, name in enumerate(self.cameras):
            rgb = cameras[name]["rgb"]
            if rgb.ndim != 5 or rgb.shape[2] != 3:
                raise ValueError(f"obs['cameras'][{name!r}]['rgb']: expected (B, To, 3, h, w), got {tuple(rgb.shape)}")
            fmap = self.input_proj[c](self.backbones[c](rgb[:, -1]))  # (B, D, h', w')
            B, D, h, w = fmap.shape
            pos = sine_positions_2d(h, w, D, fmap.dtype, fmap.device) + self.camera_embed[c]
            tokens.append(fmap.flatten(2).transpose(1, 2) + pos)
        return torch.cat(tokens, 1)

    # -- network ---------------------------------------------------------------------------------------
    def encode_latent(self, proprio: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """The CVAE encoder: ``(mu, logvar)``, each ``(B, latent_dim)``."""
        B, T, _ = actions.shape
        D = self.act.hidden_dim
        seq = torch.cat([self.cls_embed.expand(B, 1, D), self.cvae_proprio_proj(proprio)[:, None], self.cvae_action_proj(actions)], 1)
        seq = seq + sine_positions_1d(T + 2, D, seq.dtype, seq.device)
        out = self.latent_head(self.cvae_encoder(seq)[:, 0])
        return out.chunk(2, dim=-1)

    def decode(self, obs: Mapping[str, Any], proprio: Tensor, z: Tensor) -> Tensor:
        """The policy: ``z (B, latent_dim)`` -> standardised actions ``(B, Ta, A * 10)``."""
        B = proprio.shape[0]
        head = torch.stack([self.latent_proj(z), self.proprio_proj(proprio)], 1) + self.extra_pos
        memory = self.encoder(torch.cat([head, self.image_tokens(obs["cameras"])], 1))
        queries = self.query_embed.expand(B, -1, -1)
        return self.action_head(self.decoder(queries, memory))

    # -- training --------------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """L1 over the non-padded steps plus ``kl_weight`` x KL; per-part L1 under RAVEN's metric names."""
        obs = batch["obs"]
        proprio = self.proprio(obs["robots"])
        target = self.absolute_actions(batch["action"])
        if target.shape[1] != self.horizon:
            raise ValueError(f"batch['action']: expected {self.horizon} steps (model.horizon), got {target.shape[1]}")
        mu, logvar = self.encode_latent(proprio, target)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device) if generator is not None else torch.randn_like(mu)
        z = mu + (0.5 * logvar).exp() * eps
        pred = self.decode(obs, proprio, z)
        l1 = (pred - target).abs()  # (B, Ta, A * 10)
        pad = batch.get("action_is_pad")
        keep = torch.ones(l1.shape[:2], dtype=l1.dtype, device=l1.device) if pad is None else (~pad.to(l1.device).bool()).to(l1.dtype)
        per_dim = (l1 * keep[..., None]).sum((0, 1)) / keep.sum().clamp_min(1.0)
        per_dim = per_dim.reshape(len(self.robots), ACTION_DIM)
        kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp())).sum(-1).mean()
        l1_mean = per_dim.mean()
        return {
            "loss": l1_mean + self.act.kl_weight * kl,
            "loss_l1": l1_mean,
            "loss_kl": kl,
            "loss_translation": per_dim[:, 0:3].mean(),
            "loss_rotation": per_dim[:, 3:9].mean(),
            "loss_gripper": per_dim[:, 9:10].mean(),
        }

    # -- inference -------------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_absolute(
        self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """Absolute targets per arm ``{arm: {"target_pos" (B, Ta, 3), "target_quat_wxyz" (B, Ta, 4), "gripper" (B, Ta, 1)}}``
        with ``z = 0``; deterministic (``noise`` and ``generator`` are ignored)."""
        del noise, generator
        proprio = self.proprio(obs["robots"])
        z = torch.zeros(proprio.shape[0], self.act.latent_dim, dtype=proprio.dtype, device=proprio.device)
        actions = self.action_norm.unnormalize(self.decode(obs, proprio, z))
        B = actions.shape[0]
        actions = actions.reshape(B, self.horizon, len(self.robots), ACTION_DIM)
        out = {}
        for a, r in enumerate(self.robots):
            x = actions[:, :, a]
            out[r] = {
                "target_pos": x[..., 0:3],
                "target_quat_wxyz": matrix_to_quat_wxyz(rot6d_to_matrix(x[..., 3:9])),
                "gripper": x[..., 9:10],
            }
        return out

    # -- statistics ------------------------------------------------------------------------------------
    @torch.no_grad()
    def fit_statistics(self, dataset: Any, *, max_samples: int = 0, seed: int = 0) -> None:
        """Mean and standard deviation of the proprioception and of the absolute actions over every step of
        ``dataset`` (ACT's normalization); ``max_samples``/``seed`` are unused."""
        del max_samples, seed
        low = dataset.low_dim_arrays()
        obs_parts, act_parts = [], []
        for r in self.robots:
            rob, act = low["robots"][r], low["actions"][r]
            q = torch.as_tensor(np.asarray(rob["eef_quat_wxyz"]), dtype=torch.float64)
            obs_parts += [np.asarray(rob["eef_pos"]), matrix_to_rot6d(quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))).numpy(),
                          np.asarray(rob["gripper"])]
            q = torch.as_tensor(np.asarray(act["target_quat_wxyz"]), dtype=torch.float64)
            act_parts += [np.asarray(act["target_pos"]), matrix_to_rot6d(quat_wxyz_to_matrix(q / q.norm(dim=-1, keepdim=True))).numpy(),
                          np.asarray(act["gripper"])]
        self.proprio_norm.fit(torch.as_tensor(np.concatenate(obs_parts, -1)))
        self.action_norm.fit(torch.as_tensor(np.concatenate(act_parts, -1)))
