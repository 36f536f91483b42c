"""Policies behind one interface, registered by name (``--policy NAME`` in ``train.py``, ``eval.py``,
``experiment.py``, ``deploy.py``).

- :mod:`raven.policies.registry`: :func:`register_policy`, :func:`get_policy`, :func:`available_policies`;
- :mod:`raven.policies.base`: :class:`PolicyModel`, what a network implements;
- one package per policy: :mod:`raven.policies.raven`, :mod:`raven.policies.diffpo`, ... (see ``README.md``
  next to this file for how a new one plugs in).

The scripts and the training loop go through :func:`build_model` and :func:`fit_statistics` and never test a
model's type.
"""

from __future__ import annotations

from typing import Any

from raven.policies.base import LOSS_KEYS, PolicyModel
from raven.policies.registry import PolicySpec, available_policies, get_policy, register_policy

__all__ = [
    "PolicyModel",
    "PolicySpec",
    "LOSS_KEYS",
    "register_policy",
    "get_policy",
    "available_policies",
    "build_model",
    "fit_statistics",
]


def build_model(cfg: Any) -> Any:
    """The untrained network of ``cfg.policy`` (a registered name)."""
    return get_policy(cfg.policy).build_model(cfg)


def fit_statistics(model: Any, dataset: Any, *, max_samples: int, seed: int) -> None:
    """Fit ``model``'s normalization statistics from the training data (the policy of ``model.config``)."""
    config = getattr(model, "config", None)
    if config is None or not isinstance(getattr(config, "policy", None), str):
        raise TypeError(f"model: expected a policy network with a .config naming its policy, got {type(model).__name__}")
    get_policy(config.policy).fit(model, dataset, max_samples=max_samples, seed=seed)
