"""Noise injected into a scripted expert's executed actions, the labels kept clean (DART, Laskey et al. 2017).

A policy cloned from perfect demonstrations has only seen the expert's own states: a small error at test time takes
it where the data has nothing to say (a gripper a few millimetres beside a handle), and it does not recover. DART
disturbs the demonstrator instead: the environment executes a perturbed copy of each expert action, while the dataset
records the expert's action itself. The expert is closed-loop (its setpoints and phase checks read the simulator), so
the recorded chunk that follows a disturbed state is the way back to the plan, seen from where the arm actually is:
the corrections a policy needs.

The disturbance is a smooth random offset of every arm's target pose, an AR(1) (discretised Ornstein-Uhlenbeck)
process per arm: position offset ``n_t = a n_{t-1} + sqrt(1 - a^2) pos_std e_t`` with ``a = exp(-1 / correlation_steps)``,
``e_t`` standard normal in world ``x, y, z``, and likewise a rotation vector of standard deviation ``rot_std`` per
axis applied on the left (world frame). The stationary standard deviation is ``pos_std`` (``rot_std``) per axis from
the first step on. The gripper command is never disturbed.

Use::

    noise = ActionNoise(pos_std=0.004, rot_std=0.03, correlation_steps=10)
    process = noise.process(np.random.default_rng(seed), arms=["robot0"])
    executed = process.perturb(action)  # action: {arm: {"target_pos", "target_quat_wxyz", "gripper"}}
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from geotok.groups import matrix_to_quat_wxyz, quat_wxyz_to_matrix, so3_exp

__all__ = ["ActionNoise", "ActionNoiseProcess", "parse_action_noise"]


@dataclass(frozen=True)
class ActionNoise:
    """The disturbance of the executed actions (see the module docstring).

    Attributes:
        pos_std: standard deviation of the target position offset, per world axis (metres).
        rot_std: standard deviation of the target rotation offset, per axis of its rotation vector (radians).
        correlation_steps: time constant of the offsets, in control steps (``> 0``; 20 steps are 1 s at 20 Hz).
    """

    pos_std: float = 0.0
    rot_std: float = 0.0
    correlation_steps: float = 10.0

    def __post_init__(self) -> None:
        for name in ("pos_std", "rot_std"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"action noise {name}: expected a finite number >= 0, got {v!r}")
        c = self.correlation_steps
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c <= 0:
            raise ValueError(f"action noise correlation_steps: expected a finite number > 0, got {c!r}")

    @property
    def active(self) -> bool:
        """Whether the noise disturbs anything."""
        return self.pos_std > 0 or self.rot_std > 0

    def to_dict(self) -> dict[str, float]:
        """A JSON-able description (stored in the dataset's and every episode's metadata)."""
        return {k: float(v) for k, v in asdict(self).items()}

    def process(self, rng: np.random.Generator, arms: Sequence[str]) -> "ActionNoiseProcess":
        """A fresh noise process for one episode (draws from ``rng``)."""
        return ActionNoiseProcess(self, rng, arms)


class ActionNoiseProcess:
    """One episode's AR(1) offsets of each arm's target pose (see :class:`ActionNoise`)."""

    def __init__(self, noise: ActionNoise, rng: np.random.Generator, arms: Sequence[str]) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        self.noise = noise
        self.rng = rng
        self.arms = list(arms)
        self._a = math.exp(-1.0 / noise.correlation_steps)
        # stationary from the first step: the first offsets are drawn at the full standard deviation
        self.pos = {arm: rng.normal(0.0, noise.pos_std, 3) for arm in self.arms}
        self.rot = {arm: rng.normal(0.0, noise.rot_std, 3) for arm in self.arms}
        self._started = False

    def step(self) -> None:
        """Advance every arm's offsets by one control step."""
        a, b = self._a, math.sqrt(1.0 - self._a**2)
        for arm in self.arms:
            self.pos[arm] = a * self.pos[arm] + b * self.rng.normal(0.0, self.noise.pos_std, 3)
            self.rot[arm] = a * self.rot[arm] + b * self.rng.normal(0.0, self.noise.rot_std, 3)

    def offset(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """The offset :meth:`perturb` applied to ``arm``'s target at its last call (and applies, through this
        method): ``(dpos (3,), dR (3, 3))``, the executed target being ``(pos + dpos, dR @ R)``.

        Raises:
            KeyError: naming an arm the process was not made for.
        """
        if arm not in self.pos:
            raise KeyError(f"arm {arm!r} has no noise process (arms {self.arms})")
        dR = so3_exp(torch.as_tensor(self.rot[arm], dtype=torch.float64)).numpy()
        return self.pos[arm].copy(), dR

    def perturb(self, action: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
        """The executed copy of ``action``: each arm's target moved by its offsets (advanced first, except at the
        episode's first step); the gripper and any other entry unchanged. ``action`` itself is not modified.

        Raises:
            KeyError: naming an arm of ``action`` that the process was not made for.
        """
        if self._started:
            self.step()
        self._started = True
        out: dict[str, dict[str, np.ndarray]] = {}
        for arm, act in action.items():
            if arm not in self.pos:
                raise KeyError(f"action: arm {arm!r} has no noise process (arms {self.arms})")
            dpos, dR = self.offset(arm)
            new = {k: np.array(v, copy=True) for k, v in act.items()}
            new["target_pos"] = np.asarray(act["target_pos"], dtype=np.float64) + dpos
            q = torch.as_tensor(np.asarray(act["target_quat_wxyz"], dtype=np.float64))
            R = torch.as_tensor(dR) @ quat_wxyz_to_matrix(q)
            new["target_quat_wxyz"] = matrix_to_quat_wxyz(R).numpy()
            out[arm] = new
        return out


def parse_action_noise(text: str | None) -> ActionNoise | None:
    """``"pos_std=0.004,rot_std=0.03,correlation_steps=10"`` (any subset; metres, radians, steps) as an
    :class:`ActionNoise`; ``None`` or ``""`` gives ``None``.

    Raises:
        ValueError: naming the malformed or unknown key.
    """
    if text is None or not str(text).strip():
        return None
    fields = {"pos_std", "rot_std", "correlation_steps"}
    kwargs: dict[str, float] = {}
    for part in str(text).split(","):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise ValueError(f"--action-noise: expected KEY=VALUE pairs with keys {sorted(fields)}, got {part!r}")
        try:
            kwargs[key] = float(value)
        except ValueError:
            raise ValueError(f"--action-noise: {key} expected a number, got {value!r}") from None
    return ActionNoise(**kwargs)
