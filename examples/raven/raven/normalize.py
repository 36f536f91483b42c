"""Normalization of the quantities that are not already of unit scale.

Per arm, a min-max map to ``[-1, 1]`` (Diffusion Policy's "limits" mode) of

- the relative action translations (per axis, in the end-effector frame),
- the gripper command of the actions,
- the observed gripper state (fed to the end-effector token).

The 6D rotations are left as they are (their entries lie in ``[-1, 1]``). All of these quantities are
expressed in end-effector frames or are scalars, so normalizing them per axis keeps the policy
equivariant. The statistics are buffers of :class:`Normalizer`, so they are saved in the model's
weights (and so in every checkpoint).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

from raven.actions import ACTION_DIM, GRIPPER, TRANSLATION

__all__ = ["MinMax", "Standardize", "Normalizer"]

_RANGE_EPS = 1e-4


class MinMax(nn.Module):
    """Affine map ``x -> (x - centre) * scale`` sending ``[min, max]`` to ``[-1, 1]`` per dimension.

    Dimensions with a range below ``1e-4`` are only centred (scale 1). Buffers: ``centre (D,)``, ``scale (D,)``.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("centre", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    @torch.no_grad()
    def fit(self, values: Tensor) -> None:
        """Set the statistics from samples ``(N, D)``."""
        if values.ndim != 2 or values.shape[1] != self.centre.shape[0] or values.shape[0] == 0:
            raise ValueError(f"values: expected (N > 0, {self.centre.shape[0]}), got {tuple(values.shape)}")
        lo, hi = values.min(0).values.double(), values.max(0).values.double()
        span = hi - lo
        scale = torch.where(span > _RANGE_EPS, 2.0 / span.clamp_min(_RANGE_EPS), torch.ones_like(span))
        self.centre.copy_((lo + hi) / 2)
        self.scale.copy_(scale)

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.centre.to(x.dtype)) * self.scale.to(x.dtype)

    def unnormalize(self, y: Tensor) -> Tensor:
        return y / self.scale.to(y.dtype) + self.centre.to(y.dtype)


class Standardize(nn.Module):
    """Affine map ``x -> (x - mean) / std`` per dimension (``std`` floored at ``min_std``).

    Buffers: ``mean (D,)``, ``std (D,)``.
    """

    def __init__(self, dim: int, min_std: float = 1e-3) -> None:
        super().__init__()
        self.min_std = float(min_std)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, values: Tensor) -> None:
        """Set the statistics from samples ``(N, D)``."""
        if values.ndim != 2 or values.shape[1] != self.mean.shape[0] or values.shape[0] == 0:
            raise ValueError(f"values: expected (N > 0, {self.mean.shape[0]}), got {tuple(values.shape)}")
        v = values.double()
        self.mean.copy_(v.mean(0))
        self.std.copy_(v.std(0, correction=0).clamp_min(self.min_std))

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def unnormalize(self, y: Tensor) -> Tensor:
        return y * self.std.to(y.dtype) + self.mean.to(y.dtype)


class Normalizer(nn.Module):
    """Statistics for each arm (in the order of ``gripper_dims``).

    Args:
        gripper_dims: per arm, the size ``G`` of the observed gripper state.
    """

    def __init__(self, gripper_dims: Sequence[int]) -> None:
        super().__init__()
        if len(gripper_dims) == 0:
            raise ValueError("gripper_dims: expected at least one arm")
        self.translation = nn.ModuleList([MinMax(3) for _ in gripper_dims])
        self.gripper_action = nn.ModuleList([MinMax(1) for _ in gripper_dims])
        self.gripper_state = nn.ModuleList([MinMax(int(g)) for g in gripper_dims])

    @property
    def num_arms(self) -> int:
        return len(self.translation)

    @torch.no_grad()
    def fit(self, relative_actions: Sequence[Tensor], gripper_states: Sequence[Tensor]) -> None:
        """Fit from per-arm samples: ``relative_actions[a] (N, 10)``, ``gripper_states[a] (M, G_a)``."""
        if len(relative_actions) != self.num_arms or len(gripper_states) != self.num_arms:
            raise ValueError(f"relative_actions, gripper_states: expected {self.num_arms} arms each")
        for a in range(self.num_arms):
            rel = relative_actions[a].reshape(-1, ACTION_DIM)
            self.translation[a].fit(rel[:, TRANSLATION])
            self.gripper_action[a].fit(rel[:, GRIPPER])
            self.gripper_state[a].fit(gripper_states[a].reshape(-1, gripper_states[a].shape[-1]))

    def normalize_actions(self, relative: Tensor) -> Tensor:
        """``(B, A, K, 10)`` relative actions -> normalized (translation and gripper mapped, rotation as is)."""
        return self._map(relative, inverse=False)

    def unnormalize_actions(self, normalized: Tensor) -> Tensor:
        """Inverse of :meth:`normalize_actions`."""
        return self._map(normalized, inverse=True)

    def normalize_gripper_state(self, arm: int, state: Tensor) -> Tensor:
        """``(..., G)`` observed gripper state of arm ``arm`` -> ``[-1, 1]`` range."""
        return self.gripper_state[arm].normalize(state)

    def _map(self, x: Tensor, inverse: bool) -> Tensor:
        if x.ndim < 3 or x.shape[-3] != self.num_arms or x.shape[-1] != ACTION_DIM:
            raise ValueError(f"actions: expected (..., {self.num_arms}, K, {ACTION_DIM}), got {tuple(x.shape)}")
        arms = []
        for a in range(self.num_arms):
            xa = x[..., a, :, :]
            t, g = self.translation[a], self.gripper_action[a]
            f = (lambda m, v: m.unnormalize(v)) if inverse else (lambda m, v: m.normalize(v))
            arms.append(torch.cat([f(t, xa[..., TRANSLATION]), xa[..., 3:9], f(g, xa[..., GRIPPER])], -1))
        return torch.stack(arms, -3)
