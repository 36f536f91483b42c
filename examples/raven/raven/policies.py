"""Which network a configuration trains: RAVEN (``policy = "raven"``) or the Diffusion Policy baseline
(``policy = "diffpo"``). Both share the data, the training loop, checkpoints, :class:`raven.policy.RavenPolicy`
(the closed-loop wrapper) and evaluation; only the network and its normalization statistics differ."""

from __future__ import annotations

from typing import Any

from torch import nn

from raven.config import Config

__all__ = ["POLICIES", "build_model", "fit_statistics"]

POLICIES = ("raven", "diffpo")


def build_model(cfg: Config) -> nn.Module:
    """The untrained network of ``cfg.policy``."""
    if cfg.policy == "raven":
        from raven.model import RavenModel

        return RavenModel(cfg)
    if cfg.policy == "diffpo":
        from raven.baseline.diffpo import DiffusionPolicyModel

        return DiffusionPolicyModel(cfg, cfg.diffpo)
    raise ValueError(f"cfg.policy: unknown policy {cfg.policy!r}; expected one of {POLICIES}")


def fit_statistics(model: nn.Module, dataset: Any, *, max_samples: int, seed: int) -> None:
    """Fit the model's normalization statistics from the training data."""
    from raven.baseline.diffpo import DiffusionPolicyModel, fit_diffpo_normalizer
    from raven.model import RavenModel, fit_normalizer

    if isinstance(model, RavenModel):
        fit_normalizer(model, dataset, max_samples=max_samples, seed=seed)
    elif isinstance(model, DiffusionPolicyModel):
        fit_diffpo_normalizer(model, dataset)
    else:
        raise TypeError(f"model: expected a RavenModel or DiffusionPolicyModel, got {type(model).__name__}")
