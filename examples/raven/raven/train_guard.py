"""Stop a training run at its first non-finite loss, naming the step and the batch's episodes.

:class:`NonFiniteGuard` is updated every step without a host synchronisation on a GPU (the flags and the
first bad step's episode ids are kept on the device with ``torch.where``) and checked on the host at every
log step and before every checkpoint, so a NaN model is never saved. On a CPU device there is nothing to
synchronise and it checks every step.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import Tensor

from raven.errors import NonFiniteLossError

__all__ = ["NonFiniteGuard"]


class NonFiniteGuard:
    """Remembers the first step whose loss was not finite and the episodes of its batch.

    Args:
        device: the training device.
        episode_names: optional map from a sample's ``episode`` id to a file name for the message.
        check_every_step: check on the host at every :meth:`update` (default: on a CPU device only).
    """

    def __init__(self, device: torch.device, episode_names: Mapping[int, str] | None = None,
                 check_every_step: bool | None = None) -> None:
        self.device = torch.device(device)
        self.check_every_step = self.device.type == "cpu" if check_every_step is None else bool(check_every_step)
        self.names = dict(episode_names or {})
        self._bad_step = torch.full((), -1, dtype=torch.long, device=self.device)
        self._episodes: Tensor | None = None
        self._times: Tensor | None = None

    def update(self, loss: Tensor, step: int, batch: Mapping[str, Any]) -> None:
        """Record ``step`` (1-based, the step this loss belongs to) if ``loss`` is the first non-finite one."""
        bad = ~torch.isfinite(loss.detach()).all()
        first = bad & (self._bad_step < 0)
        self._bad_step = torch.where(first, torch.full_like(self._bad_step, int(step)), self._bad_step)
        episodes, times = batch.get("episode"), batch.get("t")
        if isinstance(episodes, Tensor):
            episodes = episodes.to(self.device).reshape(-1)
            self._episodes = episodes if self._episodes is None or self._episodes.shape != episodes.shape else \
                torch.where(first, episodes, self._episodes)
            if isinstance(times, Tensor):
                times = times.to(self.device).reshape(-1)
                self._times = times if self._times is None or self._times.shape != times.shape else \
                    torch.where(first, times, self._times)
        if self.check_every_step:
            self.check()

    def check(self) -> None:
        """Raise :class:`~raven.errors.NonFiniteLossError` if a non-finite loss was seen (one host sync)."""
        step = int(self._bad_step)
        if step < 0:
            return
        where = "the batch carries no episode ids"
        if self._episodes is not None:
            ids = [int(e) for e in self._episodes.cpu()]
            ts = [int(t) for t in self._times.cpu()] if self._times is not None else [None] * len(ids)
            seen: dict[int, list[int]] = {}
            for e, t in zip(ids, ts):
                seen.setdefault(e, []).append(t)
            where = "the batch's samples come from episodes " + ", ".join(
                f"{self.names.get(e, e)} (t = {', '.join(str(t) for t in sorted(set(v)) if t is not None)})" for e, v in seen.items()
            )
        raise NonFiniteLossError(
            f"training stopped: the loss is not finite at step {step}; {where}. Check them with "
            "`python examples/raven/check_dataset.py <dataset>` (no checkpoint was written after the bad step)"
        )
