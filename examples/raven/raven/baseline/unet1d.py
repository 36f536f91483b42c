"""A 1D temporal U-Net with FiLM conditioning: Diffusion Policy's denoiser architecture.

The network maps a noisy action trajectory ``(B, T, action_dim)``, a diffusion timestep ``(B,)`` and a
global conditioning vector ``(B, cond_dim)`` (observation features) to a trajectory of the same shape.
Each residual block modulates its features with a per-channel scale and bias predicted from the
conditioning (FiLM), as in Chi et al. (2023). The defaults are Diffusion Policy's image-policy defaults.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn


class SinusoidalPositionEmbedding(nn.Module):
    """Sinusoidal embedding of a scalar per sample: ``(B,) -> (B, dim)``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim % 2:
            raise ValueError(f"dim must be even, got {dim}")
        self.dim = dim

    def forward(self, x: Tensor) -> Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=x.device, dtype=torch.float32) / (half - 1))
        angles = x.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, keeping the temporal length."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int = 8) -> None:
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM modulation from ``cond`` in between, plus a residual connection.

    Shapes: ``x (B, in_channels, T)``, ``cond (B, cond_dim)`` -> ``(B, out_channels, T)``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        cond_dim: int,
        kernel_size: int = 5,
        n_groups: int = 8,
        cond_predict_scale: bool = True,
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(in_channels, out_channels, kernel_size, n_groups), Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)]
        )
        self.out_channels = out_channels
        self.cond_predict_scale = cond_predict_scale
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, out_channels * (2 if cond_predict_scale else 1)))
        self.residual = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        out = self.blocks[0](x)
        film = self.cond_encoder(cond)[..., None]
        if self.cond_predict_scale:
            scale, bias = film.chunk(2, dim=1)
            out = scale * out + bias
        else:
            out = out + film
        out = self.blocks[1](out)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Diffusion Policy's conditional 1D U-Net.

    Args:
        input_dim: action dimension per step.
        global_cond_dim: size of the observation conditioning vector.
        diffusion_step_embed_dim: size of the timestep embedding.
        down_dims: channel widths of the U-Net levels (Diffusion Policy: ``(512, 1024, 2048)``).
        kernel_size: temporal convolution kernel size.
        n_groups: GroupNorm groups.
        cond_predict_scale: FiLM with scale and bias (True) or bias only.

    The horizon must be divisible by ``2 ** (len(down_dims) - 1)``.
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        diffusion_step_embed_dim: int = 128,
        down_dims: Sequence[int] = (512, 1024, 2048),
        kernel_size: int = 5,
        n_groups: int = 8,
        cond_predict_scale: bool = True,
    ) -> None:
        super().__init__()
        dims = [input_dim, *down_dims]
        dsed = diffusion_step_embed_dim
        self.step_encoder = nn.Sequential(
            SinusoidalPositionEmbedding(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed)
        )
        cond_dim = dsed + global_cond_dim
        block = lambda i, o: ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups, cond_predict_scale)  # noqa: E731
        levels = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for index, (c_in, c_out) in enumerate(levels):
            last = index == len(levels) - 1
            self.down.append(
                nn.ModuleList([block(c_in, c_out), block(c_out, c_out), nn.Conv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity()])
            )
        mid = dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        # every up level upsamples; the full-resolution skip of the first down level stays unused (as in Diffusion Policy)
        for c_in, c_out in reversed(levels[1:]):
            self.up.append(nn.ModuleList([block(c_out * 2, c_in), block(c_in, c_in), nn.ConvTranspose1d(c_in, c_in, 4, 2, 1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], input_dim, 1))
        self.downsampling_factor = 2 ** (len(down_dims) - 1)

    def forward(self, sample: Tensor, timestep: Tensor, global_cond: Tensor) -> Tensor:
        """``sample (B, T, input_dim)``, ``timestep (B,)`` or scalar, ``global_cond (B, global_cond_dim)``."""
        if sample.shape[1] % self.downsampling_factor:
            raise ValueError(f"sample horizon {sample.shape[1]} must be divisible by {self.downsampling_factor}")
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        timestep = timestep.reshape(-1).expand(sample.shape[0]).to(sample.device)
        embedding = self.step_encoder[0](timestep).to(global_cond.dtype)  # float32 sinusoids; the model may be float64
        cond = torch.cat([self.step_encoder[1:](embedding), global_cond], dim=-1)
        x = sample.transpose(1, 2)
        skips = []
        for res1, res2, downsample in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, cond)
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(res2(res1(x, cond), cond))
        return self.final(x).transpose(1, 2)
