"""RAVEN-abs (``--policy raven-abs``, appendix D of the RAVEN paper): RAVEN's SE(3)-equivariant encoder, then an
EquiBot-style decoder of absolute world-frame targets: the tokens are decanonicalized and pooled, the mean of
their points is an offset that makes the decoder translation-equivariant, and a Vector-Neuron 1D U-Net trained
with flow matching makes it rotation-equivariant."""

from raven.policies.raven_abs.config import RavenAbsConfig, cpu_small, paper
from raven.policies.raven_abs.model import RavenAbsModel
from raven.policies.raven_abs.unet import EquivariantUnet1d
from raven.policies.registry import register_policy

__all__ = ["RavenAbsConfig", "RavenAbsModel", "EquivariantUnet1d", "SPEC"]

SPEC = register_policy(
    "raven-abs",
    RavenAbsConfig,
    RavenAbsModel,
    sections=("model", "flow", "data", "train", "raven_abs"),
    presets={"cpu-small": cpu_small, "paper": paper},
    summary="RAVEN-abs: RAVEN's encoder, an equivariant U-Net decoder of absolute targets (flow matching)",
    loss_name="flow-matching loss",
)
