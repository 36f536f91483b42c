"""ACT's closed loop: temporal ensembling (Zhao et al., 2023, section 3.3).

With ``act.temporal_agg`` on, the policy predicts a chunk of ``Ta`` targets at *every* step and executes, at step
``t``, the weighted mean of all the predictions made for ``t`` by the chunks still covering it:
``a_t = sum_i w_i A_i[t] / sum_i w_i`` with ``w_i = exp(-k i)``, ``i = 0`` for the oldest prediction (ACT's
``k = 0.01``: the older predictions weigh slightly more). Positions and gripper commands are averaged directly; the
orientations as quaternions, each flipped onto the hemisphere of the oldest one before averaging, then
renormalized (close rotations, as consecutive predictions are). With ``temporal_agg`` off, it is the usual
:class:`raven.policy.RavenPolicy` (execute ``n_action_steps`` of each chunk).
"""

from __future__ import annotations

from collections import deque
from typing import Any, Mapping

import numpy as np

from raven.policy import RavenPolicy

__all__ = ["ACTPolicy", "ensemble"]


def ensemble(predictions: list[dict[str, dict[str, np.ndarray]]], k: float) -> dict[str, dict[str, np.ndarray]]:
    """Weighted mean of predictions for one step, oldest first: ``{arm: {"target_pos" (3,), "target_quat_wxyz" (4,),
    "gripper" (1,)}}`` each; weights ``exp(-k i)``."""
    if not predictions:
        raise ValueError("predictions: expected at least one prediction for this step")
    w = np.exp(-k * np.arange(len(predictions)))
    w = w / w.sum()
    out: dict[str, dict[str, np.ndarray]] = {}
    for arm in predictions[0]:
        pos = sum(wi * p[arm]["target_pos"] for wi, p in zip(w, predictions))
        grip = sum(wi * p[arm]["gripper"] for wi, p in zip(w, predictions))
        ref = predictions[0][arm]["target_quat_wxyz"]
        quat = np.zeros(4)
        for wi, p in zip(w, predictions):
            q = p[arm]["target_quat_wxyz"]
            quat = quat + wi * (q if np.dot(q, ref) >= 0 else -q)
        quat = quat / np.linalg.norm(quat)
        out[arm] = {"target_pos": pos, "target_quat_wxyz": quat if quat[0] >= 0 else -quat, "gripper": grip}
    return out


class ACTPolicy(RavenPolicy):
    """:class:`raven.policy.RavenPolicy` with ACT's temporal ensembling when ``config.act.temporal_agg`` is set."""

    def __init__(self, model: Any, config: Any, **kwargs: Any) -> None:
        super().__init__(model, config, **kwargs)
        self.temporal_agg = bool(config.act.temporal_agg)
        self.k = float(config.act.temporal_agg_k)
        # per future step (0 = the next one), the predictions made for it so far, oldest first
        self._pending: deque[list[dict[str, dict[str, np.ndarray]]]] = deque()

    def reset(self) -> None:
        super().reset()
        self._pending.clear()

    def needs_frames(self) -> bool:
        return True if self.temporal_agg else super().needs_frames()

    def select_action(self, obs: Mapping[str, Any]) -> dict[str, dict[str, np.ndarray]]:
        """The next action; with temporal ensembling, a new chunk is predicted at every call."""
        if not self.temporal_agg:
            return super().select_action(obs)
        self._push(obs)
        chunk = self._predict(None)
        horizon = next(iter(chunk.values()))["target_pos"].shape[0]
        while len(self._pending) < horizon:
            self._pending.append([])
        for j in range(horizon):
            self._pending[j].append({arm: {f: v[j] for f, v in fields.items()} for arm, fields in chunk.items()})
        return ensemble(self._pending.popleft(), self.k)
