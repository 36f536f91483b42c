"""RAVEN (``--policy raven``): ray-based geometric tokens, a GTA transformer encoder, an end-effector-relative
action decoder trained with flow matching. The network lives in :mod:`raven.model` (with :mod:`raven.encoder`,
:mod:`raven.decoder`, :mod:`raven.flow`); its own section is ``flow`` (:class:`raven.config.FlowConfig`), its
architecture is in the shared ``model`` section, and its presets are :mod:`raven.config`'s."""

from raven.config import FlowConfig
from raven.model import RavenModel, fit_normalizer
from raven.policies.registry import register_policy

SPEC = register_policy(
    "raven",
    FlowConfig,
    RavenModel,
    section="flow",
    sections=("model", "flow", "data", "train"),
    fit_statistics=fit_normalizer,
    summary="RAVEN: SE(3)-equivariant geometric tokens, relative actions, flow matching",
    loss_name="flow-matching loss",
)
