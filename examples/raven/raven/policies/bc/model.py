"""The ``bc`` network: per-camera strided CNNs + proprioception -> MLP -> a chunk of absolute targets.

Per camera, the frame of the last observation step (``uint8 (B, 3, h, w)``, scaled to ``[-0.5, 0.5]``;
at training randomly shifted by up to ``bc.shift_pad`` pixels) goes through ``len(bc.cnn_widths)`` stride-2
3 x 3 convolutions with GroupNorm and ReLU, then a global average pool. The features of every camera and, per
arm, the current end-effector position, 6D rotation and gripper state (standardised) feed an MLP that outputs
``A x Ta`` absolute 10-vectors (position, 6D rotation, gripper; :func:`raven.actions.absolute_to_vectors`).
The loss is the mean squared error of the standardised targets.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from raven.actions import ACTION_DIM, GRIPPER, ROTATION, TRANSLATION, absolute_to_vectors, vectors_to_absolute
from raven.normalize import Standardize
from raven.policies.base import PolicyModel

__all__ = ["ConvEncoder", "BCModel", "random_shift"]


def random_shift(images: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """Shift every image of ``(N, C, H, W)`` by its own random offset in ``[-pad, pad]`` pixels (replicated
    border; DrQ's augmentation). ``pad = 0`` returns ``images``."""
    if pad <= 0:
        return images
    N, _, H, W = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    off = torch.randint(0, 2 * pad + 1, (N, 2), generator=generator, device="cpu").to(images.device)
    rows = (off[:, 0:1] + torch.arange(H, device=images.device))  # (N, H)
    cols = (off[:, 1:2] + torch.arange(W, device=images.device))  # (N, W)
    idx_r = rows[:, None, :, None].expand(N, padded.shape[1], H, padded.shape[-1])
    out = padded.gather(2, idx_r)
    idx_c = cols[:, None, None, :].expand(N, padded.shape[1], H, W)
    return out.gather(3, idx_c)


class ConvEncoder(nn.Module):
    """Stride-2 3 x 3 convolutions with GroupNorm and ReLU, then a global average pool.

    Args:
        widths: output channels per layer (4 layers in the bc recipe).
        groups: GroupNorm groups (reduced to a divisor of each width).

    ``forward``: ``(N, 3, h, w)`` float -> ``(N, widths[-1])``.
    """

    def __init__(self, widths: Sequence[int], groups: int = 8) -> None:
        super().__init__()
        widths = [int(w) for w in widths]
        if not widths or min(widths) < 1:
            raise ValueError(f"widths: expected positive channel counts, got {tuple(widths)}")
        if groups < 1:
            raise ValueError(f"groups: expected >= 1, got {groups}")
        layers: list[nn.Module] = []
        c_in = 3
        for w in widths:
            g = max(d for d in range(1, min(groups, w) + 1) if w % d == 0)
            layers += [nn.Conv2d(c_in, w, 3, stride=2, padding=1), nn.GroupNorm(g, w), nn.ReLU(inplace=True)]
            c_in = w
        self.net = nn.Sequential(*layers)
        self.out_channels = widths[-1]

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"x: expected (N, 3, h, w), got {tuple(x.shape)}")
        return self.net(x).mean(dim=(-2, -1))


class BCModel(PolicyModel):
    """The ``bc`` floor.

    Args:
        config: a :class:`raven.config.Config` with ``policy = "bc"``; ``config.model`` describes the data
            (``cameras``, ``robots``, ``gripper_dims``, ``horizon``), ``config.bc`` sizes the network.
    """

    def __init__(self, config: Any) -> None:
        super().__init__()
        mc, bc = config.model, config.bc
        if not mc.cameras or not mc.robots:
            raise ValueError("config: model.cameras and model.robots must be set (train.py fills them from the dataset)")
        if len(mc.gripper_dims) != len(mc.robots):
            raise ValueError(f"config: model.gripper_dims: expected one per robot ({len(mc.robots)}), got {mc.gripper_dims}")
        if bc.mlp_layers < 1 or bc.mlp_hidden < 1:
            raise ValueError(f"config: bc.mlp_layers, bc.mlp_hidden: expected >= 1, got {bc.mlp_layers}, {bc.mlp_hidden}")
        if bc.shift_pad < 0:
            raise ValueError(f"config: bc.shift_pad: expected >= 0, got {bc.shift_pad}")
        self.config = config
        self.cameras, self.robots = list(mc.cameras), list(mc.robots)
        self.horizon = int(mc.horizon)
        self.encoders = nn.ModuleList([ConvEncoder(bc.cnn_widths, bc.group_norm_groups) for _ in self.cameras])
        self.proprio_size = sum(3 + 6 + int(g) for g in mc.gripper_dims)
        self.action_size = len(self.robots) * self.horizon * ACTION_DIM
        width = len(self.cameras) * self.encoders[0].out_channels + self.proprio_size
        layers: list[nn.Module] = []
        for _ in range(bc.mlp_layers):
            layers += [nn.Linear(width, bc.mlp_hidden), nn.ReLU(inplace=True)]
            width = bc.mlp_hidden
        layers.append(nn.Linear(width, self.action_size))
        self.head = nn.Sequential(*layers)
        self.proprio_norm = Standardize(self.proprio_size)
        self.action_norm = Standardize(len(self.robots) * ACTION_DIM)

    @property
    def dtype(self) -> torch.dtype:
        return self.head[-1].weight.dtype

    # -- features ----------------------------------------------------------------------------------
    def proprio(self, robots: Mapping[str, Mapping[str, Tensor]]) -> Tensor:
        """Current end-effector position, 6D rotation and gripper state per arm: ``(B, proprio_size)``."""
        parts = []
        for r in self.robots:
            rob = robots[r]
            pos, quat, grip = (rob[k][:, -1].to(self.dtype) for k in ("eef_pos", "eef_quat_wxyz", "gripper"))
            parts.append(absolute_to_vectors(pos, quat, grip[..., :1])[..., :9])
            parts.append(grip)
        return torch.cat(parts, -1)

    def features(self, obs: Mapping[str, Any]) -> Tensor:
        """The MLP's input ``(B, cameras * widths[-1] + proprio_size)``."""
        missing = [c for c in self.cameras if c not in obs["cameras"]]
        if missing:
            raise ValueError(f"obs: cameras {missing} missing; the policy was trained with {self.cameras}")
        feats = []
        for c, name in enumerate(self.cameras):
            rgb = obs["cameras"][name]["rgb"]
            if rgb.ndim != 5 or rgb.shape[2] != 3:
                raise ValueError(f"obs['cameras'][{name!r}]['rgb']: expected (B, To, 3, h, w), got {tuple(rgb.shape)}")
            x = rgb[:, -1].to(self.dtype) / 255.0 - 0.5
            if self.training:
                x = random_shift(x, self.config.bc.shift_pad)
            feats.append(self.encoders[c](x))
        feats.append(self.proprio_norm.normalize(self.proprio(obs["robots"])))
        return torch.cat(feats, -1)

    def target_vectors(self, action: Mapping[str, Mapping[str, Tensor]]) -> Tensor:
        """Absolute targets ``(B, Ta, A * 10)``."""
        parts = []
        for r in self.robots:
            act = action[r]
            parts.append(absolute_to_vectors(act["target_pos"].to(self.dtype), act["target_quat_wxyz"].to(self.dtype),
                                             act["gripper"].to(self.dtype)))
        return torch.cat(parts, -1)

    def _predict_normalized(self, obs: Mapping[str, Any]) -> Tensor:
        out = self.head(self.features(obs))
        return out.reshape(out.shape[0], self.horizon, len(self.robots) * ACTION_DIM)

    # -- PolicyModel -------------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """L2 of the standardised absolute targets, every step of the chunk (padded ones too, like Diffusion Policy)."""
        target = self.action_norm.normalize(self.target_vectors(batch["action"]))
        if target.shape[1] != self.horizon:
            raise ValueError(f"batch['action']: expected {self.horizon} steps, got {target.shape[1]}")
        err = (self._predict_normalized(batch["obs"]) - target) ** 2
        per = err.mean(dim=(0, 1)).reshape(len(self.robots), ACTION_DIM)
        return {
            "loss": err.mean(),
            "loss_translation": per[:, TRANSLATION].mean(),
            "loss_rotation": per[:, ROTATION].mean(),
            "loss_gripper": per[:, GRIPPER].mean(),
        }

    @torch.no_grad()
    def fit_statistics(self, dataset: Any, *, max_samples: int = 0, seed: int = 0) -> None:
        """Mean and standard deviation of the proprioception and of the absolute targets over every step."""
        low = dataset.low_dim_arrays()
        proprio, actions = [], []
        f64 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
        for r in self.robots:
            rob, act = low["robots"][r], low["actions"][r]
            grip = f64(rob["gripper"])
            proprio += [absolute_to_vectors(f64(rob["eef_pos"]), f64(rob["eef_quat_wxyz"]), grip[..., :1])[..., :9], grip]
            actions.append(absolute_to_vectors(f64(act["target_pos"]), f64(act["target_quat_wxyz"]), f64(act["gripper"])))
        self.proprio_norm.fit(torch.cat(proprio, -1))
        self.action_norm.fit(torch.cat(actions, -1))

    @torch.no_grad()
    def predict_absolute(
        self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """Absolute targets per arm (deterministic: ``noise`` and ``generator`` are ignored)."""
        vec = self.action_norm.unnormalize(self._predict_normalized(obs))
        out = {}
        for a, r in enumerate(self.robots):
            pos, quat, grip = vectors_to_absolute(vec[..., a * ACTION_DIM:(a + 1) * ACTION_DIM])
            out[r] = {"target_pos": pos, "target_quat_wxyz": quat, "gripper": grip}
        return out
