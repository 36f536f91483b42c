"""The policy registry: one entry per policy name, each naming its configuration dataclass and its network.

A policy package (``raven/policies/<pkg>/__init__.py``, ``<pkg>`` the name with ``-`` replaced by ``_``) calls
:func:`register_policy` when it is imported; :func:`get_policy` imports only the package asked for, on first use,
so the scripts only ever see names and one policy's dependencies never load for another.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping

if TYPE_CHECKING:
    from raven.config import Config

__all__ = ["PolicySpec", "register_policy", "get_policy", "available_policies", "SHARED_SECTIONS"]

#: the configuration sections every policy shares (data description and crops, data, optimisation)
SHARED_SECTIONS = ("model", "data", "train")


@dataclass(frozen=True)
class PolicySpec:
    """What the scripts know about one policy.

    Attributes:
        name: the ``--policy`` name (``"raven"``, ``"bc"``, ...).
        config_cls: the dataclass of the policy's own configuration section.
        model_cls: the network, built as ``model_cls(config)`` from the whole :class:`raven.config.Config`.
        section: the name of its section in :class:`~raven.config.Config` (``config.<section>``, overrides
            ``<section>.field=value``, a key of ``config.json``).
        sections: every section it reads, in ``--help`` order (the shared ones and its own).
        presets: per preset name, a function adjusting a fresh preset :class:`~raven.config.Config`
            for this policy (its optimisation budget, its section's sizes).
        fit_statistics: ``fit_statistics(model, dataset, *, max_samples, seed)``; default: the model's
            own ``fit_statistics`` method.
        closed_loop_cls: the closed-loop wrapper (``reset``/``select_action``/``predict_action_chunk``),
            built as ``closed_loop_cls(model, config, device=..., **kwargs)``; default
            :class:`raven.policy.RavenPolicy`.
        summary: one line for ``--help`` and error messages.
        inference_fields: fields of its own section that only the closed loop or the sampler reads, so a
            checkpoint may be evaluated with other values (``eval.py --set <section>.<field>=...``; the shared
            ones are :data:`raven.checkpoint.INFERENCE_OVERRIDES`).
        loss_name: what ``compute_loss`` returns as ``"loss"``, for plots (``loss.png``'s axis).
    """

    name: str
    config_cls: type
    model_cls: type
    section: str
    sections: tuple[str, ...]
    presets: Mapping[str, Callable[["Config"], None]] = field(default_factory=dict)
    fit_statistics: Callable[..., None] | None = None
    closed_loop_cls: type | None = None
    summary: str = ""
    inference_fields: tuple[str, ...] = ()
    loss_name: str = "training loss"

    def build_model(self, config: "Config") -> Any:
        """The untrained network for ``config``."""
        return self.model_cls(config)

    def fit(self, model: Any, dataset: Any, *, max_samples: int, seed: int) -> None:
        """Fit the network's normalization statistics from the training data."""
        if self.fit_statistics is not None:
            self.fit_statistics(model, dataset, max_samples=max_samples, seed=seed)
        else:
            model.fit_statistics(dataset, max_samples=max_samples, seed=seed)

    def closed_loop(self) -> type:
        if self.closed_loop_cls is not None:
            return self.closed_loop_cls
        from raven.policy import RavenPolicy

        return RavenPolicy


_REGISTRY: dict[str, PolicySpec] = {}


def register_policy(
    name: str,
    config_cls: type,
    model_cls: type,
    *,
    section: str | None = None,
    sections: tuple[str, ...] | None = None,
    presets: Mapping[str, Callable[["Config"], None]] | None = None,
    fit_statistics: Callable[..., None] | None = None,
    closed_loop_cls: type | None = None,
    summary: str = "",
    inference_fields: tuple[str, ...] = (),
    loss_name: str = "training loss",
) -> PolicySpec:
    """Register a policy under ``name`` (lower case, digits and ``-``).

    Args:
        name: the ``--policy`` name.
        config_cls: a dataclass (every field with a default and a ``#`` comment or docstring line: ``--help``
            shows them).
        model_cls: an ``nn.Module`` taking the whole :class:`~raven.config.Config`; see
            :class:`raven.policies.base.PolicyModel` for what it implements.
        section: its section's name in the config (default: ``name`` with ``-`` replaced by ``_``).
        sections: the sections it reads, default ``("model", "data", "train", section)``.
        presets: ``{"cpu-small": fn, "paper": fn}``, each ``fn(config)`` adjusting a fresh preset in place.
        fit_statistics: a function fitting the statistics, when the model has no ``fit_statistics`` method.
        closed_loop_cls: a closed-loop wrapper other than :class:`raven.policy.RavenPolicy`.
        summary: one line describing the policy.
        inference_fields: fields of ``config_cls`` that may differ at inference from training (the weights do
            not depend on them).
        loss_name: what its training loss is, for plots (``"flow-matching loss"``).

    Re-registering a name with the same classes is a no-op (a module imported twice); other clashes raise.
    """
    if not isinstance(name, str) or not name or not all(c.isalnum() or c == "-" for c in name) or name != name.lower():
        raise ValueError(f"name: expected a lower-case policy name of letters, digits and '-', got {name!r}")
    if not dataclasses.is_dataclass(config_cls) or not isinstance(config_cls, type):
        raise TypeError(f"config_cls: expected a dataclass type, got {config_cls!r}")
    if not isinstance(model_cls, type):
        raise TypeError(f"model_cls: expected a class, got {model_cls!r}")
    section = section or name.replace("-", "_")
    known = {f.name for f in dataclasses.fields(config_cls)}
    unknown = [f for f in inference_fields if f not in known]
    if unknown:
        raise ValueError(f"inference_fields: {unknown} are not fields of {config_cls.__name__}")
    spec = PolicySpec(
        name=name,
        config_cls=config_cls,
        model_cls=model_cls,
        section=section,
        sections=tuple(sections) if sections is not None else (*SHARED_SECTIONS, section),
        presets=dict(presets or {}),
        fit_statistics=fit_statistics,
        closed_loop_cls=closed_loop_cls,
        summary=summary,
        inference_fields=tuple(inference_fields),
        loss_name=str(loss_name),
    )
    old = _REGISTRY.get(name)
    if old is not None:
        if old.model_cls is model_cls and old.config_cls is config_cls:
            return old
        raise ValueError(f"name: policy {name!r} is already registered ({old.model_cls.__module__}.{old.model_cls.__name__})")
    for other in _REGISTRY.values():
        if other.section == section and other.config_cls is not config_cls:
            raise ValueError(f"section: {section!r} is already the section of policy {other.name!r}")
    _REGISTRY[name] = spec
    return spec


def _packages() -> dict[str, str]:
    """The policy packages under :mod:`raven.policies`, by policy name (``raven_abs`` -> ``raven-abs``), without
    importing them (a package's heavy dependencies load only when its policy is used)."""
    import raven.policies as pkg

    return {info.name.replace("_", "-"): info.name for info in pkgutil.iter_modules(pkg.__path__) if info.ispkg}


def _import_package(name: str) -> None:
    """Import the package of policy ``name`` (it registers itself); a failure raises naming the package."""
    module = _packages().get(name)
    if module is None:
        return
    try:
        importlib.import_module(f"raven.policies.{module}")
    except Exception as exc:
        raise ValueError(f"policy: the package of policy {name!r} (raven.policies.{module}) failed to import: "
                         f"{type(exc).__name__}: {exc}") from exc


def available_policies() -> tuple[str, ...]:
    """The policy names: every package under :mod:`raven.policies` and whatever else registered, sorted."""
    return tuple(sorted(set(_REGISTRY) | set(_packages())))


def get_policy(name: str) -> PolicySpec:
    """The :class:`PolicySpec` of ``name`` (importing its package on first use); an unknown name raises
    ``ValueError`` listing the known ones."""
    if name not in _REGISTRY:
        _import_package(name)
    if name not in _REGISTRY:
        raise ValueError(f"policy: unknown policy {name!r}; known policies: {', '.join(available_policies())}")
    return _REGISTRY[name]


def section_owner(section: str) -> PolicySpec | None:
    """The policy whose own section is named ``section`` (``None`` if none is). A package's section is by default
    its package name, so only that package is imported to find out."""
    for spec in _REGISTRY.values():
        if spec.section == section:
            return spec
    name = section.replace("_", "-")
    if name in _packages():
        _import_package(name)
    for spec in _REGISTRY.values():
        if spec.section == section:
            return spec
    return None
