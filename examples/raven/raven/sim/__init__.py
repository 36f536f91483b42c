"""RAVEN in simulation: robosuite environments with camera parameters, scripted experts, data collection.

- :mod:`raven.sim.cameras`  intrinsics / extrinsics / images of MuJoCo cameras in the project's conventions
- :mod:`raven.sim.env`      :class:`RavenSimEnv`: observations and absolute end-effector actions (DESIGN.md contract)
- :mod:`raven.sim.tasks`    per-task defaults (cameras, step limits)
- :mod:`raven.sim.experts`  scripted experts from privileged sim state
- :mod:`raven.sim.planar`   angles in the table's plane (rotation about z, heading, wrapping)
- :mod:`raven.sim.collect`  parallel, resumable collection of successful expert episodes
- :mod:`raven.sim.replay`   replay of recorded robosuite demonstrations: re-rendered cameras, absolute targets
- :mod:`raven.sim.viewpoint`, :mod:`raven.sim.world_frame`  evaluation perturbations (camera viewpoint, world frame)

Importing this package does not import robosuite; the submodules do when used.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["RavenSimEnv", "make", "get_task", "task_names", "make_expert", "collect"]

_LAZY = {
    "RavenSimEnv": ("raven.sim.env", "RavenSimEnv"),
    "make": ("raven.sim.env", "make"),
    "get_task": ("raven.sim.tasks", "get_task"),
    "task_names": ("raven.sim.tasks", "task_names"),
    "make_expert": ("raven.sim.experts", "make_expert"),
    "collect": ("raven.sim.collect", "collect"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'raven.sim' has no attribute {name!r}")
