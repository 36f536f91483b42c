"""What a policy's network implements, so that the data, the training loop, checkpoints, the closed-loop
wrapper, evaluation and deployment work with it unchanged.

Two objects per policy, as in LeRobot's split between the network and the action queue:

- the **network** (:class:`PolicyModel`, an ``nn.Module`` built from the whole :class:`raven.config.Config`):
  ``compute_loss(batch)`` (also ``forward``), ``fit_statistics(dataset, ...)`` and
  ``predict_absolute(obs, ...)``, batched torch in and out;
- the **closed-loop policy** (:class:`raven.policy.RavenPolicy` unless the policy registers its own):
  ``reset()``, ``select_action(obs)``, ``predict_action_chunk(obs)`` on one numpy observation step, keeping
  the observation history and the queue of actions; it calls the network's ``predict_absolute``.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import Tensor, nn

__all__ = ["PolicyModel", "LOSS_KEYS"]

#: the loss dictionary's keys that ``metrics.csv`` has columns for (others are averaged but not logged)
LOSS_KEYS = ("loss", "loss_translation", "loss_rotation", "loss_gripper")


class PolicyModel(nn.Module):
    """Base class of a policy network.

    Batches are the "Training samples" of DESIGN.md with a batch dimension ``B``: ``batch["obs"]["cameras"][name]``
    (``rgb uint8 (B, To, 3, h, w)``, ``intrinsics (B, To, 3, 3)``, ``extrinsics (B, To, 4, 4)`` camera-to-world,
    OpenCV), ``batch["obs"]["robots"][arm]`` (``eef_pos (B, To, 3)``, ``eef_quat_wxyz (B, To, 4)``, ``gripper
    (B, To, G)``), ``batch["action"][arm]`` (``target_pos (B, Ta, 3)``, ``target_quat_wxyz (B, Ta, 4)``,
    ``gripper (B, Ta, 1)``, absolute, world frame) and ``batch["action_is_pad"] (B, Ta)``.

    Subclasses set ``self.config`` (the :class:`~raven.config.Config`) and implement the three methods below.
    """

    config: Any

    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """The training loss of a batch: ``{"loss": scalar, ...}``; ``loss`` is optimised, and the keys of
        :data:`LOSS_KEYS` that are present are logged (``loss_translation``, ``loss_rotation``, ``loss_gripper``).
        Validation passes a seeded ``generator`` for whatever the loss draws (noise, times), so its values are
        comparable across steps."""
        raise NotImplementedError

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """Same as :meth:`compute_loss` (DistributedDataParallel wraps ``forward``)."""
        return self.compute_loss(batch)

    def fit_statistics(self, dataset: Any, *, max_samples: int, seed: int) -> None:
        """Fit the normalization statistics (buffers, so they are saved with the weights) from a
        :class:`raven.data.SequenceDataset` (``dataset.low_dim_arrays()`` gives every low-dimensional stream)."""
        raise NotImplementedError

    def prepare_batch(self, batch: Mapping[str, Any]) -> Mapping[str, Any]:
        """A training batch as :meth:`compute_loss` takes it, checked and typed where it enters (the training loop
        calls it on the host, before the device copy). This default passes the batch through; RAVEN's network
        types the observation and checks the targets once (:meth:`raven.model.RavenModel.prepare_batch`)."""
        return batch

    def prepare_observation(self, obs: Mapping[str, Any]) -> Any:
        """The observation batch as :meth:`predict_absolute` takes it, built where the data enters (on the host):
        :class:`raven.policy.RavenPolicy` calls it once per prediction before moving the batch to the device. This
        default passes the dict through; RAVEN's network validates it once and types it (:mod:`raven.observation`)."""
        return obs

    @torch.no_grad()
    def predict_absolute(
        self, obs: Mapping[str, Any], noise: Tensor | None = None, generator: torch.Generator | None = None
    ) -> dict[str, dict[str, Tensor]]:
        """A chunk of absolute world-frame targets for a batch of observation histories ``(B, To, ...)``:
        ``{arm: {"target_pos" (B, Ta, 3), "target_quat_wxyz" (B, Ta, 4), "gripper" (B, Ta, 1)}}``.

        ``noise`` (a fixed initial sample, its shape the policy's) and ``generator`` matter only to sampling
        policies; a deterministic policy ignores them.
        """
        raise NotImplementedError

    def predict_action_chunk(self, obs: Mapping[str, Any], **kwargs: Any) -> dict[str, dict[str, Tensor]]:
        """Alias of :meth:`predict_absolute` (LeRobot's name for it)."""
        return self.predict_absolute(obs, **kwargs)
