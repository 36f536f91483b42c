"""Flow matching (appendix C of the RAVEN paper, hyperparameters from PointFlowMatch).

Time convention (the one geotok uses everywhere): **noise at t = 0, data at t = 1**.

- path: ``x_t = (1 - t) x0 + t x1`` with ``x0 ~ N(0, noise_scale^2 I)`` and ``x1`` the data;
- target velocity: ``x1 - x0``; time ``t ~ U[0, 1]`` ("uniform SNR sampling");
- sampling: integrate ``dx/dt = v(x, t)`` from ``t = 0`` to ``t = 1`` with explicit Euler steps on
  an exponential schedule: step sizes ``dt_k ∝ exp(-scale * k / K)``, normalised to sum to 1, so the
  first steps (near the noise) are the largest. ``scale = 0`` gives uniform steps.

The velocity model is any callable ``v(x_t, t) -> velocity`` with ``x_t`` of shape ``(B, ...)`` and
``t`` of shape ``(B,)``; :class:`FlowMatching` is independent of RAVEN and tested on a toy problem.

The loss of the flow-matching policies on RAVEN's action layout (10 numbers per arm and step:
translation, 6D rotation, gripper, :mod:`raven.actions`) is kept in one place for all of them:
:func:`action_loss_weights` builds the weight vector once, :func:`weighted_action_loss` turns the
squared errors of a batch into the weighted loss and its three logged parts.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from raven.actions import ACTION_DIM, GRIPPER, ROTATION, TRANSLATION

__all__ = ["FlowMatching", "time_schedule", "action_loss_weights", "weighted_action_loss"]

VelocityFn = Callable[[Tensor, Tensor], Tensor]


def time_schedule(
    num_steps: int, schedule: str = "exp", exp_scale: float = 4.0, *, dtype: torch.dtype = torch.float32
) -> tuple[Tensor, Tensor]:
    """Integration times and step sizes.

    Args:
        num_steps: number of Euler steps ``K``.
        schedule: ``"exp"`` (PointFlowMatch's exponential schedule) or ``"linear"`` (uniform).
        exp_scale: the exponential schedule's scale (4.0 in the paper).

    Returns:
        ``(t0, dt)``, both ``(K,)``: step ``k`` evaluates the velocity at ``t0[k]`` and advances by
        ``dt[k]``; ``t0[0] = 0``, ``t0[k+1] = t0[k] + dt[k]`` and ``sum(dt) = 1``.
    """
    if not isinstance(num_steps, int) or num_steps < 1:
        raise ValueError(f"num_steps: expected a positive integer, got {num_steps!r}")
    grid = torch.arange(num_steps, dtype=torch.float64) / num_steps
    if schedule == "linear":
        dt = torch.full((num_steps,), 1.0 / num_steps, dtype=torch.float64)
    elif schedule == "exp":
        dt = torch.exp(-float(exp_scale) * grid)
        dt = dt / dt.sum()
    else:
        raise ValueError(f"schedule: expected 'exp' or 'linear', got {schedule!r}")
    t0 = torch.cat([torch.zeros(1, dtype=torch.float64), torch.cumsum(dt, 0)[:-1]])
    return t0.to(dtype), dt.to(dtype)


class FlowMatching:
    """Conditional flow matching on a linear path (noise at t = 0, data at t = 1).

    Args:
        num_steps: Euler steps used by :meth:`sample` (10 in the paper).
        schedule: ``"exp"`` or ``"linear"`` step schedule.
        exp_scale: scale of the exponential schedule (4.0).
        noise_scale: standard deviation of the noise ``x0`` (1.0).
        sample_noise_scale: standard deviation of the starting noise in :meth:`sample` (default
            ``noise_scale``); smaller values sample closer to the mode of the learned distribution
            (a "temperature"), ``0`` starts every trajectory from ``x0 = 0`` (deterministic).
    """

    def __init__(
        self,
        num_steps: int = 10,
        schedule: str = "exp",
        exp_scale: float = 4.0,
        noise_scale: float = 1.0,
        sample_noise_scale: float | None = None,
    ) -> None:
        time_schedule(num_steps, schedule, exp_scale)  # validates
        if not noise_scale > 0:
            raise ValueError(f"noise_scale: expected a positive number, got {noise_scale!r}")
        if sample_noise_scale is not None and not sample_noise_scale >= 0:
            raise ValueError(f"sample_noise_scale: expected a number >= 0 or None, got {sample_noise_scale!r}")
        self.num_steps, self.schedule, self.exp_scale = num_steps, schedule, float(exp_scale)
        self.noise_scale = float(noise_scale)
        self.sample_noise_scale = self.noise_scale if sample_noise_scale is None else float(sample_noise_scale)

    # -- training ---------------------------------------------------------------------------------
    def sample_time(self, batch: int, *, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``t ~ U[0, 1]``, shape ``(batch,)``, with ``like``'s dtype and device."""
        return torch.rand(batch, generator=generator, device=like.device, dtype=like.dtype)

    def sample_noise(self, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``x0 ~ N(0, noise_scale^2 I)`` with ``like``'s shape, dtype and device."""
        return self.noise_scale * torch.randn(like.shape, generator=generator, device=like.device, dtype=like.dtype)

    @staticmethod
    def interpolate(x0: Tensor, x1: Tensor, t: Tensor) -> Tensor:
        """``x_t = (1 - t) x0 + t x1``; ``t`` of shape ``(B,)`` broadcasts over the trailing dims."""
        t = t.reshape(t.shape + (1,) * (x1.ndim - t.ndim))
        return (1 - t) * x0 + t * x1

    @staticmethod
    def target_velocity(x0: Tensor, x1: Tensor) -> Tensor:
        """The velocity of the linear path: ``x1 - x0``."""
        return x1 - x0

    def training_pair(
        self, x1: Tensor, *, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Draw ``(x_t, t, target)`` for data ``x1 (B, ...)``: the inputs and target of the loss."""
        x0 = self.sample_noise(x1, generator)
        t = self.sample_time(x1.shape[0], like=x1, generator=generator)
        return self.interpolate(x0, x1, t), t, self.target_velocity(x0, x1)

    # -- sampling ---------------------------------------------------------------------------------
    def draw_noise(
        self,
        shape: tuple[int, ...],
        *,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> Tensor:
        """The start ``x0 ~ N(0, sample_noise_scale^2 I)`` of :meth:`sample` when it is given no ``noise``
        (the same numbers for the same generator state)."""
        return self.sample_noise_scale * torch.randn(shape, generator=generator, dtype=dtype, device=device)

    @torch.no_grad()  # not inference_mode: torch.compile cannot trace input views under it
    def sample(
        self,
        velocity: VelocityFn,
        shape: tuple[int, ...] | None = None,
        *,
        noise: Tensor | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
        return_trajectory: bool = False,
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """Integrate from noise (t = 0) to data (t = 1).

        Args:
            velocity: ``v(x_t (B, ...), t (B,)) -> (B, ...)``.
            shape: shape of ``x`` when ``noise`` is not given.
            noise: a fixed ``x0`` (already scaled: used as is); makes sampling deterministic. Without
                it, ``x0 ~ N(0, sample_noise_scale^2 I)``.
            return_trajectory: also return the list of intermediate states (``K + 1`` of them).
        """
        if noise is None:
            if shape is None:
                raise ValueError("shape: required when noise is not given")
            x = self.draw_noise(shape, generator=generator, dtype=dtype, device=device)
        else:
            if not isinstance(noise, Tensor):
                raise TypeError(f"noise: expected a torch.Tensor, got {type(noise).__name__}")
            if shape is not None and tuple(noise.shape) != tuple(shape):
                raise ValueError(f"noise: expected shape {tuple(shape)}, got {tuple(noise.shape)}")
            x = noise
        t0, dt = time_schedule(self.num_steps, self.schedule, self.exp_scale, dtype=torch.float64)
        trajectory = [x]
        for k in range(self.num_steps):
            # tensors, not float(): no host round trip, and torch.compile keeps one graph
            t = t0[k].to(dtype=x.dtype, device=x.device).expand(x.shape[0])
            x = x + dt[k].to(dtype=x.dtype, device=x.device) * velocity(x, t)
            if return_trajectory:
                trajectory.append(x)
        return (x, trajectory) if return_trajectory else x


# -- the weighted loss on RAVEN's action layout ---------------------------------------------------
def action_loss_weights(translation: float, rotation: float, gripper: float) -> Tensor:
    """The ``(10,)`` weight of every action number: ``translation`` on the 3 translation numbers,
    ``rotation`` on the 6 of the 6D rotation, ``gripper`` on the gripper (``flow.*_weight``)."""
    weights = torch.zeros(ACTION_DIM)
    weights[TRANSLATION], weights[ROTATION], weights[GRIPPER] = translation, rotation, gripper
    return weights


def weighted_action_loss(err: Tensor, weights: Tensor, keep: Tensor | None = None) -> dict[str, Tensor]:
    """The weighted flow-matching loss of squared errors on the action layout, and its parts.

    Every part is the mean squared error over the batch, the arms, the steps that count and its
    own action numbers; the loss weights each part by the weight of its numbers (one value per
    part, from :func:`action_loss_weights`).

    Args:
        err: ``(B, A, Ta, 10)`` squared errors (velocity minus target, squared).
        weights: ``(10,)`` weights from :func:`action_loss_weights`.
        keep: ``(B, Ta)`` bool, ``True`` where a step counts (not padding); ``None``: every step
            counts.

    Returns:
        ``{"loss", "loss_translation", "loss_rotation", "loss_gripper"}`` (scalars); ``loss`` is the
        weighted sum that is optimised.
    """
    if err.ndim != 4 or err.shape[-1] != ACTION_DIM:
        raise ValueError(f"err: expected (B, A, Ta, {ACTION_DIM}), got {tuple(err.shape)}")
    if tuple(weights.shape) != (ACTION_DIM,):
        raise ValueError(f"weights: expected ({ACTION_DIM},), got {tuple(weights.shape)}")
    if keep is not None and (keep.dtype != torch.bool or tuple(keep.shape) != (err.shape[0], err.shape[2])):
        raise ValueError(f"keep: expected a bool tensor ({err.shape[0]}, {err.shape[2]}), got {keep.dtype} {tuple(keep.shape)}")
    if keep is None:
        per_dim = err.mean((0, 1, 2))
    else:
        k = keep.to(err.dtype)[:, None, :, None]
        per_dim = (err * k).sum((0, 1, 2)) / (k.sum() * err.shape[1]).clamp_min(1)
    w = weights.to(err.dtype)
    parts = {
        "loss_translation": per_dim[TRANSLATION].mean(),
        "loss_rotation": per_dim[ROTATION].mean(),
        "loss_gripper": per_dim[GRIPPER].mean(),
    }
    loss = (
        w[TRANSLATION][0] * parts["loss_translation"]
        + w[ROTATION][0] * parts["loss_rotation"]
        + w[GRIPPER][0] * parts["loss_gripper"]
    )
    return {"loss": loss, **parts}
