"""Diffusion Policy (``--policy diffpo``, Chi et al. 2023): per-camera ResNet features and world-frame
proprioception condition a 1D temporal U-Net that denoises absolute actions (DDPM). The network lives in
:mod:`raven.baseline.diffpo`; its own section is ``diffpo`` (:class:`raven.config.DiffPoConfig`), its backbone
sizes are the shared ``model`` section's. With ``model.pretrained_backbone`` set to a torchvision-format
ResNet-18 state dict it is the paper's DiffPo (Pre)."""

from raven.baseline.diffpo import DiffusionPolicyModel, fit_diffpo_normalizer
from raven.config import DiffPoConfig
from raven.policies.registry import register_policy


def _cpu_small(cfg) -> None:
    """The shared cpu-small preset, with the learning rate the baseline was tuned at (1e-3; RAVEN's is 2e-3)."""
    cfg.train.lr = 1e-3


SPEC = register_policy(
    "diffpo",
    DiffPoConfig,
    DiffusionPolicyModel,
    section="diffpo",
    presets={"cpu-small": _cpu_small},
    fit_statistics=lambda model, dataset, **kw: fit_diffpo_normalizer(model, dataset),
    summary="Diffusion Policy: ResNet features, 1D U-Net denoising absolute actions (DDPM)",
    inference_fields=("num_inference_steps",),
    loss_name="denoising loss (noise MSE)",
)
