"""EquiDiffPo (``--policy equidiffpo``, Wang et al., CoRL 2024): a C8-equivariant diffusion policy built with escnn.

The agent-view image goes through a C_N-steerable ResNet, the other cameras (eye in hand) through a plain ResNet;
an equivariant linear layer fuses them with the proprioception, and an equivariant 1D U-Net (Diffusion Policy's,
shared across the group elements) denoises absolute or relative actions (DDPM). See
``docs/raven/policies/equidiffpo.rst`` for the symmetry it has and where it is only approximate.
"""

from raven.policies.equidiffpo.config import EquiDiffPoConfig, cpu_small, paper
from raven.policies.equidiffpo.model import EquiDiffPoModel
from raven.policies.registry import register_policy

__all__ = ["EquiDiffPoConfig", "EquiDiffPoModel", "SPEC"]

SPEC = register_policy(
    "equidiffpo",
    EquiDiffPoConfig,
    EquiDiffPoModel,
    presets={"cpu-small": cpu_small, "paper": paper},
    summary="EquiDiffPo: C8-equivariant image encoder and 1D U-Net (escnn), DDPM over absolute or relative actions",
    inference_fields=("num_inference_steps",),
    loss_name="denoising loss (noise MSE)",
)
