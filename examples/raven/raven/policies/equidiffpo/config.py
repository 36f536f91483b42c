"""EquiDiffPo's configuration section (``--policy equidiffpo``, section ``equidiffpo``).

Defaults are those of Wang et al.'s released image configuration (``train_equi_diffusion_unet_abs.yaml``
of EquiDiffPo): C8, 128 hidden regular fields in the image encoder, an action embedding of 64 regular
fields, a U-Net with ``(512, 1024, 2048)`` channels, DDPM with 100 steps (``squaredcos_cap_v2``, epsilon
prediction) and 100 inference steps, absolute actions.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EquiDiffPoConfig", "ACTION_SPACES", "cpu_small", "paper"]

ACTION_SPACES = ("absolute", "relative")


@dataclass
class EquiDiffPoConfig:
    """EquiDiffPo (Wang et al., CoRL 2024): a C_N-equivariant image encoder and 1D U-Net denoiser (escnn)."""

    order: int = 8  # N of the cyclic group C_N of rotations about the world vertical axis (EquiDiffPo: 8)
    agentview_camera: str = ""  # the camera read by the equivariant encoder ("" = the first camera); the others go through a plain ResNet
    enc_n_hidden: int = 128  # regular fields of the encoder output and of the observation features per step
    enc_blocks: int = 2  # equivariant residual blocks per encoder stage (EquiDiffPo: 2)
    act_emb_dim: int = 64  # regular fields of the action embedding fed to the U-Net
    down_dims: tuple[int, ...] = (512, 1024, 2048)  # U-Net channel widths per level
    kernel_size: int = 5  # U-Net temporal kernel
    n_groups: int = 8  # U-Net GroupNorm groups
    diffusion_step_embed_dim: int = 128  # size of the diffusion timestep embedding
    cond_predict_scale: bool = True  # FiLM with scale and bias
    num_train_timesteps: int = 100  # DDPM training steps
    num_inference_steps: int = 100  # DDPM steps at inference
    beta_schedule: str = "squaredcos_cap_v2"  # DDPM noise schedule
    action_space: str = "absolute"  # "absolute" world-frame targets or "relative" world-frame offsets from the current end effector

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field out of range (the model calls it: overrides bypass ``__init__``)."""
        if self.action_space not in ACTION_SPACES:
            raise ValueError(f"equidiffpo.action_space: expected one of {ACTION_SPACES}, got {self.action_space!r}")
        if self.order < 1 or self.order % 4:
            raise ValueError(f"equidiffpo.order: expected a positive multiple of 4 (rot90 must be a group element), got {self.order}")
        for name in ("enc_n_hidden", "act_emb_dim", "enc_blocks", "num_train_timesteps", "num_inference_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"equidiffpo.{name}: expected a positive integer, got {getattr(self, name)}")


def cpu_small(cfg) -> None:
    """Learns within minutes on 2 CPU cores: 16 hidden regular fields, one residual block per stage, an action
    embedding of 8 regular fields, a ``(32, 64, 128)`` U-Net (run 8 times per sample, once per group element),
    20 of the 100 DDPM steps at inference; batch 32, AdamW 2e-3 with 50 warm-up steps, EMA capped at 0.999
    (the shared cpu-small training settings), 1500 steps."""
    e = cfg.equidiffpo
    e.enc_n_hidden = 16
    e.enc_blocks = 1
    e.act_emb_dim = 8
    e.down_dims = (32, 64, 128)
    e.diffusion_step_embed_dim = 32
    e.num_inference_steps = 20
    cfg.train.steps = 1500


def paper(cfg) -> None:
    """EquiDiffPo's released image setting: the defaults above; AdamW 1e-4 (betas 0.95, 0.999, weight decay 1e-6),
    500 warm-up steps, EMA (power 0.75, max 0.9999) are the shared paper preset's; EquiDiffPo trains at batch 128."""
    cfg.train.batch_size = 128
