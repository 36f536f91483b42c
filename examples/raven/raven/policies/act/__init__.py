"""ACT (``--policy act``, Zhao et al., 2023): Action Chunking with Transformers. A transformer encoder-decoder over
the cameras' ResNet features and the proprioception predicts a chunk of absolute targets; a CVAE over the chunk
(KL weight 10) is trained with it, and the closed loop ensembles the overlapping chunks (temporal ensembling).
See ``docs/raven/policies/act.rst``."""

from raven.policies.act.closed_loop import ACTPolicy
from raven.policies.act.config import ACTConfig, cpu_small, paper
from raven.policies.act.model import ACTModel
from raven.policies.registry import register_policy

__all__ = ["ACTConfig", "ACTModel", "ACTPolicy", "SPEC"]

SPEC = register_policy(
    "act",
    ACTConfig,
    ACTModel,
    presets={"cpu-small": cpu_small, "paper": paper},
    closed_loop_cls=ACTPolicy,
    summary="ACT: transformer encoder-decoder with a CVAE over the action chunk, temporal ensembling",
    inference_fields=("temporal_agg", "temporal_agg_k"),
    loss_name="L1 + KL loss",
)
