"""ACT's closed loop: temporal ensembling (Zhao et al., 2023, section 3.3).

With ``act.temporal_agg`` on, the policy predicts a chunk of ``Ta`` targets at *every* step and executes, at step
``t``, the weighted mean of all the predictions made for ``t`` by the chunks still covering it:
``a_t = sum_i w_i A_i[t] / sum_i w_i`` with ``w_i = exp(-k i)``, ``i = 0`` for the oldest prediction (ACT's
``k = act.temporal_agg_k = 0.01``: the older predictions weigh slightly more). That is
:class:`raven.policy.RavenPolicy` with ``chunk_blending = "ensemble"`` and ``n_action_steps = 1``
(:class:`raven.blending.ChunkBlender` averages the poses on SE(3)), which this class sets from ACT's own fields.
With ``temporal_agg`` off it is the usual closed loop of ``model.n_action_steps`` and ``model.chunk_blending``.
"""

from __future__ import annotations

from typing import Any

from raven.policy import RavenPolicy

__all__ = ["ACTPolicy"]


class ACTPolicy(RavenPolicy):
    """:class:`raven.policy.RavenPolicy` with ACT's temporal ensembling when ``config.act.temporal_agg`` is set
    (explicit ``n_action_steps``, ``blending`` or ``ensemble_decay`` arguments still win)."""

    def __init__(self, model: Any, config: Any, **kwargs: Any) -> None:
        self.temporal_agg = bool(config.act.temporal_agg)
        if self.temporal_agg:
            kwargs.setdefault("n_action_steps", 1)
            kwargs.setdefault("blending", "ensemble")
            kwargs.setdefault("ensemble_decay", float(config.act.temporal_agg_k))
        super().__init__(model, config, **kwargs)
