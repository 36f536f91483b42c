"""``bc`` (``--policy bc``): the plain floor. Chunked behaviour cloning with a small strided CNN per camera
(GroupNorm, global average pooling), the current end-effector pose (position, 6D rotation) and gripper state,
and an MLP head regressing the chunk of absolute targets (position, 6D rotation, gripper) with an L2 loss on
standardised targets; random-shift augmentation. No geometry, no equivariance, no sampling."""

from raven.policies.bc.config import BCConfig, cpu_small, paper
from raven.policies.bc.model import BCModel, ConvEncoder
from raven.policies.registry import register_policy

__all__ = ["BCConfig", "BCModel", "ConvEncoder", "SPEC"]

SPEC = register_policy(
    "bc",
    BCConfig,
    BCModel,
    presets={"cpu-small": cpu_small, "paper": paper},
    summary="plain behaviour cloning: a CNN per camera, an MLP regressing absolute targets (L2)",
    loss_name="L2 loss (standardised targets)",
)
