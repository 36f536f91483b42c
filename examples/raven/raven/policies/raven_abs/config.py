"""Configuration of RAVEN-abs (section ``raven_abs``) and its presets.

RAVEN-abs reads RAVEN's ``model`` section (encoder) and ``flow`` section (flow matching, loss weights) as they
are; its own section sizes the equivariant U-Net decoder.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["RavenAbsConfig", "cpu_small", "paper"]


@dataclass
class RavenAbsConfig:
    """The EquiBot-style decoder of absolute targets (appendix D)."""

    unet_dims: tuple[int, ...] = (128, 256, 512)  # U-Net channels per level (as many scalars and vectors)
    kernel_size: int = 5  # temporal convolution kernel
    n_groups: int = 8  # GroupNorm groups of the scalar channels


def cpu_small(cfg) -> None:
    """RAVEN's cpu-small encoder and optimisation with a two-level U-Net of 32 / 64 channels."""
    cfg.raven_abs.unet_dims = (32, 64)


def paper(cfg) -> None:
    """RAVEN's paper setting with the default three-level U-Net."""
