"""ACT's configuration section (``--policy act``, section ``act``) and its presets.

Defaults are those of Zhao et al. (2023) and their released ``imitate_episodes.py``: a 512-wide transformer with
8 heads, 4 encoder and 7 decoder layers, feed-forward width 3200, dropout 0.1, post-norm, a 32-dimensional CVAE
latent with KL weight 10, an L1 loss, AdamW with learning rate 1e-5 and weight decay 1e-4, temporal ensembling
with weights ``exp(-0.01 i)``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ACTConfig", "cpu_small", "paper"]


@dataclass
class ACTConfig:
    """ACT (Zhao et al., 2023): a transformer encoder-decoder over camera features and proprioception, with a CVAE
    over the action chunk."""

    hidden_dim: int = 512  # width of the transformer (ACT: 512)
    nheads: int = 8  # attention heads
    enc_layers: int = 4  # transformer encoder layers (the CVAE's encoder has as many)
    dec_layers: int = 7  # transformer decoder layers
    dim_feedforward: int = 3200  # feed-forward width
    dropout: float = 0.1  # dropout in the transformer
    latent_dim: int = 32  # size of the CVAE latent z
    kl_weight: float = 10.0  # weight of the KL term (ACT: 10)
    temporal_agg: bool = True  # temporal ensembling: predict every step, average the chunks' predictions for it
    temporal_agg_k: float = 0.01  # ensembling weight exp(-k i), i = 0 for the oldest prediction (ACT: 0.01)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field out of range (the model calls it)."""
        for name in ("hidden_dim", "nheads", "enc_layers", "dec_layers", "dim_feedforward", "latent_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"act.{name}: expected a positive integer, got {getattr(self, name)}")
        if self.hidden_dim % self.nheads:
            raise ValueError(f"act.hidden_dim: expected a multiple of act.nheads={self.nheads}, got {self.hidden_dim}")
        if self.hidden_dim % 4:
            raise ValueError(f"act.hidden_dim: expected a multiple of 4 (2D sine positions), got {self.hidden_dim}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"act.dropout: expected a value in [0, 1), got {self.dropout}")
        if self.kl_weight < 0 or self.temporal_agg_k < 0:
            raise ValueError(f"act.kl_weight, act.temporal_agg_k: expected non-negative values, got {self.kl_weight}, {self.temporal_agg_k}")


def _common(cfg) -> None:
    # ACT reads one observation step (the current one)
    cfg.model.n_obs_steps = 1


def cpu_small(cfg) -> None:
    """Learns within minutes on 2 CPU cores: a 64-wide transformer (4 heads, 2 + 2 layers, feed-forward 256), a
    16-dimensional latent, the narrow shared cpu-small ResNet; AdamW 3e-4 (ACT's 1e-5 is far too slow for a
    1500-step run), weight decay 1e-4, no EMA (ACT has none), 1500 steps."""
    _common(cfg)
    a = cfg.act
    a.hidden_dim, a.nheads, a.enc_layers, a.dec_layers, a.dim_feedforward, a.latent_dim = 64, 4, 2, 2, 256, 16
    cfg.train.steps = 1500
    cfg.train.lr = 3e-4
    cfg.train.weight_decay = 1e-4
    cfg.train.warmup_steps = 0
    cfg.train.ema = False


def paper(cfg) -> None:
    """ACT's own setting: the defaults above, AdamW 1e-5 with weight decay 1e-4, batch 8, no warm-up, no EMA."""
    _common(cfg)
    cfg.train.lr = 1e-5
    cfg.train.weight_decay = 1e-4
    cfg.train.batch_size = 8
    cfg.train.warmup_steps = 0
    cfg.train.ema = False
