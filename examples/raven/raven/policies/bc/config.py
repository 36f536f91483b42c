"""Configuration of the ``bc`` floor (section ``bc``) and its presets."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BCConfig", "cpu_small", "paper"]


@dataclass
class BCConfig:
    """Chunked behaviour cloning: a strided CNN per camera, an MLP head regressing absolute targets (L2)."""

    cnn_widths: tuple[int, ...] = (64, 128, 256, 256)  # output channels of the stride-2 3x3 convolutions, one per layer
    group_norm_groups: int = 8  # GroupNorm groups after every convolution
    mlp_hidden: int = 512  # width of the MLP head's hidden layers
    mlp_layers: int = 2  # hidden layers of the MLP head
    shift_pad: int = 4  # random-shift augmentation at training: pad by this many pixels, crop back (0 = off)


def cpu_small(cfg) -> None:
    """Learns within minutes on 2 CPU cores: 1500 steps at batch 64, AdamW 1e-3 with a cosine decay, no EMA."""
    cfg.bc.cnn_widths = (32, 64, 128, 128)
    cfg.bc.mlp_hidden = 256
    cfg.train.steps = 1500
    cfg.train.batch_size = 64
    cfg.train.lr = 1e-3
    cfg.train.warmup_steps = 0
    cfg.train.ema = False
    cfg.train.val_every = 250
    cfg.train.checkpoint_every = 500


def paper(cfg) -> None:
    """The same recipe at the default widths, for a GPU: AdamW 1e-3, cosine decay, no EMA."""
    cfg.train.lr = 1e-3
    cfg.train.warmup_steps = 0
    cfg.train.ema = False
