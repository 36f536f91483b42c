"""Where the deployment loop's actions come from: the policy's own queue (synchronous) or chunks computed in the
background while the previous one executes (asynchronous), blended by :class:`raven.blending.ChunkBlender`.

Synchronous (``mode: sync``): ``policy.select_action(obs)`` every tick; the policy predicts a chunk inside the tick
whenever its queue of ``n_action_steps`` actions is empty, so that tick lasts as long as one inference.

Asynchronous (``mode: async``), per tick ``i``:

1. ``policy.observe(obs)`` adds the observation to the policy's history (every tick, so the history holds
   consecutive steps as in training);
2. a finished background prediction becomes a :class:`~raven.blending.TimedChunk` with ``start`` = the tick of the
   observation it used and ``arrival = i``: its step ``k`` is the target for tick ``start + k``, so the
   ``i - start`` steps whose time has passed are skipped (aligned to the current time step);
3. the next prediction starts from the newest history at tick ``b - d``, ``b`` the next chunk boundary (every
   ``n_action_steps`` ticks) and ``d = ceil((latency + margin_s) / period)`` ticks, ``latency`` the slowest of the
   last five measured predictions: it is ready when the executing chunk reaches the boundary and the queue never
   runs dry while predictions take less than ``(horizon - n_action_steps) * period - margin_s``;
4. the action is the blender's for tick ``i``. Only if no chunk covers the tick (the first tick, or a prediction
   slower than the horizon) does the tick wait for the prediction in flight: a *starved* tick.

The policy interface of the asynchronous mode (:class:`raven.policy.RavenPolicy` has it): ``reset()``,
``observe(obs)``, ``history_batch()`` (a snapshot of the history that later ``observe`` calls do not change) and
``predict_chunk(history) -> {arm: {field: (Ta, ...)}}`` (thread-safe with respect to ``observe``).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from raven.blending import BLENDINGS, ChunkBlender, TimedChunk

__all__ = ["INFERENCE_MODES", "AsyncChunkScheduler", "ChunkTickInfo", "InferenceSettings", "SyncActions",
           "make_action_source"]

INFERENCE_MODES = ("sync", "async")


@dataclass
class InferenceSettings:
    """How the deployment loop gets its actions (``inference`` in ``robot.yaml``).

    Attributes:
        mode: ``"sync"`` (predict inside the tick when the queue is empty) or ``"async"`` (in the background).
        blending: ``"none"``, ``"ensemble"`` (ACT's temporal ensembling) or ``"crossfade"``
            (:mod:`raven.blending`; asynchronous mode only).
        margin_s: added to the measured latency when deciding how early to start a prediction.
        ensemble_decay: ACT's ``k`` for ``"ensemble"``.
        crossfade_steps: longest crossfade in ticks (``None``: the whole overlap).
    """

    mode: str = "sync"
    blending: str = "none"
    margin_s: float = 0.05
    ensemble_decay: float = 0.01
    crossfade_steps: int | None = None

    def validate(self, where: str = "inference") -> None:
        if self.mode not in INFERENCE_MODES:
            raise ValueError(f"{where}.mode: expected one of {list(INFERENCE_MODES)}, got {self.mode!r}")
        if self.blending not in BLENDINGS:
            raise ValueError(f"{where}.blending: expected one of {list(BLENDINGS)}, got {self.blending!r}")
        if self.mode == "sync" and self.blending != "none":
            raise ValueError(f"{where}.blending: {self.blending!r} needs mode 'async' (sync chunks never overlap)")
        for key in ("margin_s", "ensemble_decay"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{where}.{key}: expected a non-negative number, got {v!r}")
        c = self.crossfade_steps
        if c is not None and (isinstance(c, bool) or not isinstance(c, int) or c < 0):
            raise ValueError(f"{where}.crossfade_steps: expected a non-negative integer or null, got {c!r}")


@dataclass
class ChunkTickInfo:
    """What the action source did in one tick (``StepInfo.chunk``).

    Attributes:
        new_chunk: a chunk arrived this tick (a chunk boundary).
        chunk_start: tick of the observation of the newest chunk that has arrived.
        ticks_late: ``arrival - start`` of that chunk: the steps skipped to align it to the current tick.
        latency_s: that chunk's prediction time in seconds.
        requested: a prediction was started this tick (from this tick's observation).
        starved: the tick waited for a prediction (no chunk covered it).
        waited_s: how long it waited.
    """

    new_chunk: bool = False
    chunk_start: int = -1
    ticks_late: int = 0
    latency_s: float = float("nan")
    requested: bool = False
    starved: bool = False
    waited_s: float = 0.0


class SyncActions:
    """The synchronous source: the policy's ``select_action`` (no :class:`ChunkTickInfo`)."""

    def __init__(self, policy: Any) -> None:
        if not (hasattr(policy, "select_action") and hasattr(policy, "reset")):
            raise TypeError(f"policy must have reset() and select_action(obs), got {type(policy).__name__}")
        self.policy = policy

    def reset(self) -> None:
        self.policy.reset()

    def next_action(self, obs: Mapping[str, Any], tick: int) -> tuple[dict[str, Any], ChunkTickInfo | None]:
        return self.policy.select_action(obs), None

    def close(self) -> None:
        pass


class AsyncChunkScheduler:
    """The asynchronous source (see the module docstring).

    Args:
        policy: ``reset``, ``observe``, ``history_batch``, ``predict_chunk``; its ``horizon`` (or
            ``config.model.horizon``) bounds how late a prediction may start.
        period: control period in seconds.
        n_action_steps: ticks between chunk boundaries.
        blender: combines overlapping chunks.
        margin_s: safety margin added to the measured latency.
        clock: monotonic clock in seconds (the loop's).
        executor: runs the predictions (default: one background thread, started by the first prediction and shut
            down by :meth:`close`).
    """

    def __init__(
        self,
        policy: Any,
        period: float,
        n_action_steps: int,
        blender: ChunkBlender,
        *,
        margin_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
        executor: Executor | None = None,
    ) -> None:
        missing = [m for m in ("reset", "observe", "history_batch", "predict_chunk") if not hasattr(policy, m)]
        if missing:
            raise TypeError(
                f"policy: asynchronous inference needs reset(), observe(obs), history_batch() and "
                f"predict_chunk(history); {type(policy).__name__} lacks {missing}"
            )
        if not period > 0:
            raise ValueError(f"period: expected a positive number of seconds, got {period!r}")
        if not isinstance(n_action_steps, int) or n_action_steps < 1:
            raise ValueError(f"n_action_steps: expected a positive int, got {n_action_steps!r}")
        self.policy, self.period, self.n_action_steps, self.blender = policy, float(period), n_action_steps, blender
        self.margin_s, self.clock = float(margin_s), clock
        self._own_executor = executor is None
        self.executor = executor
        self.latencies: deque[float] = deque(maxlen=5)
        self._pending: tuple[Future, int, int] | None = None  # (future, observation tick, boundary it is for)
        self._boundary = 0  # tick at which the next chunk should take over
        self._newest: tuple[int, int, float] = (-1, 0, float("nan"))  # start, ticks late, latency of the newest chunk

    # -- the schedule ----------------------------------------------------------------------------------------------
    def delay_ticks(self) -> int:
        """``d``: ticks between starting a prediction and needing it (measured latency plus margin)."""
        latency = max(self.latencies) if self.latencies else 0.0
        return max(1, math.ceil((latency + self.margin_s) / self.period))

    def reset(self) -> None:
        """A new episode: forget the history, the chunks and any prediction in flight (its result is dropped)."""
        if self._pending is not None:
            self._pending[0].cancel()
        self._pending = None
        self.policy.reset()
        self.blender.reset()
        self._boundary = 0
        self._newest = (-1, 0, float("nan"))

    def _predict(self, history: Any) -> tuple[Any, float]:
        t0 = self.clock()
        chunk = self.policy.predict_chunk(history)
        return chunk, self.clock() - t0

    def _submit(self, tick: int) -> None:
        if self.executor is None:
            self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="raven-inference")
        self._pending = (self.executor.submit(self._predict, self.policy.history_batch()), tick, self._boundary)

    def _collect(self, tick: int, wait: bool = False) -> bool:
        """Add the finished prediction (waiting for it with ``wait``) as a chunk arriving at ``tick``."""
        if self._pending is None:
            return False
        future, start, boundary = self._pending
        if not wait and not future.done():
            return False
        chunk, latency = future.result()  # re-raises the prediction's error in the loop's thread
        self._pending = None
        self.latencies.append(latency)
        self.blender.add(TimedChunk(chunk, start=start, arrival=tick))
        self._newest = (start, tick - start, latency)
        # the next boundary after the one this chunk was for, and after now (a late chunk skips boundaries)
        self._boundary = max(boundary, tick) + self.n_action_steps
        return True

    def next_action(self, obs: Mapping[str, Any], tick: int) -> tuple[dict[str, Any], ChunkTickInfo]:
        """Observe, collect a finished chunk, start the next prediction when due, return this tick's action."""
        info = ChunkTickInfo()
        self.policy.observe(obs)
        info.new_chunk = self._collect(tick)
        if self._pending is None and self.blender.chunks and tick >= self._boundary - self.delay_ticks():
            self._submit(tick)
            info.requested = True
        action = self.blender.action_at(tick)
        if action is None:  # the queue ran dry (first tick, or a prediction slower than the horizon): wait
            info.starved = True
            if self._pending is None:
                self._submit(tick)
                info.requested = True
            t0 = self.clock()
            info.new_chunk = self._collect(tick, wait=True) or info.new_chunk
            info.waited_s = self.clock() - t0
            action = self.blender.action_at(tick)
            if action is None:
                raise RuntimeError(f"the chunk predicted for tick {tick} does not cover it (horizon too short)")
        info.chunk_start, info.ticks_late, info.latency_s = self._newest
        return action, info

    def close(self) -> None:
        """Stop the background thread (a prediction in flight finishes; its result is dropped)."""
        self._pending = None
        if self._own_executor and self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None


def make_action_source(policy: Any, settings: InferenceSettings | None, *, period: float, n_action_steps: int,
                       clock: Callable[[], float] = time.monotonic, executor: Executor | None = None) -> Any:
    """:class:`SyncActions` or :class:`AsyncChunkScheduler` as ``settings`` say (``None``: synchronous)."""
    settings = settings or InferenceSettings()
    settings.validate()
    if settings.mode == "sync":
        return SyncActions(policy)
    blender = ChunkBlender(settings.blending, ensemble_decay=settings.ensemble_decay,
                           crossfade_steps=settings.crossfade_steps)
    return AsyncChunkScheduler(policy, period, n_action_steps, blender, margin_s=settings.margin_s, clock=clock,
                               executor=executor)
