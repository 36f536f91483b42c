"""The deployment loop: synchronised frames -> observation -> policy -> safety filter -> arm, at a fixed rate.

One tick (5 Hz by default, the rate of the paper's demonstrations):

1. grab the newest frame of every camera and read every arm's state;
2. check the frames (:meth:`~raven.real.safety.SafetyFilter.check_frames`): none older than the stale-frame
   timeout, all within the synchronisation tolerance of each other; otherwise stop;
3. build the observation dict of the RAVEN data contract (``DESIGN.md``) with every camera's intrinsics and
   camera-to-world extrinsics *of this frame* (a wrist camera's follow the arm);
4. the action: synchronously, ``policy.select_action(obs)`` predicts a chunk of 16 absolute targets whenever its
   queue is empty and returns the first 8 of each chunk, one per tick (``n_action_steps``); asynchronously
   (``inference.mode: async``, :mod:`raven.real.async_inference`), the next chunk is predicted in the background
   from the newest observation while the current one executes, and overlapping chunks are blended
   (:mod:`raven.blending`);
5. pass each arm's target through the safety filter (workspace box, per-step translation / rotation limits) and
   stream it to the arm.

The loop stops cleanly on Ctrl-C, on a safety violation and on any exception: every arm's ``stop()`` runs in a
``finally`` block, so nothing is left commanded. A tick that takes longer than the period is counted as an overrun
and the next one starts at once (no catching up).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .async_inference import ChunkTickInfo, InferenceSettings, make_action_source
from .protocols import Arm, ArmCommand, ArmState, Camera, CameraFrame
from .safety import SafetyFilter, SafetyReport, SafetyViolation

__all__ = ["ControlLoop", "LoopResult", "StepInfo", "build_observation", "grab_frames"]

log = logging.getLogger(__name__)


def grab_frames(cameras: Mapping[str, Camera]) -> dict[str, CameraFrame]:
    """The newest frame of every camera."""
    return {name: cam.grab() for name, cam in cameras.items()}


def build_observation(frames: Mapping[str, CameraFrame], states: Mapping[str, ArmState]) -> dict[str, Any]:
    """The RAVEN observation dict from camera frames and arm states (numpy, ``DESIGN.md``)."""
    return {
        "cameras": {name: f.to_obs() for name, f in frames.items()},
        "robots": {name: s.to_obs() for name, s in states.items()},
    }


@dataclass
class StepInfo:
    """What happened in one tick (passed to ``on_step``)."""

    index: int
    time: float
    obs: dict[str, Any]
    action: dict[str, dict[str, Any]]
    commands: dict[str, ArmCommand]
    reports: dict[str, SafetyReport]
    policy_seconds: float
    tick_seconds: float = 0.0
    chunk: ChunkTickInfo | None = None  # asynchronous inference: the chunk schedule in this tick


@dataclass
class LoopResult:
    """How a run ended.

    Attributes:
        steps: ticks completed (commands sent).
        reason: ``"max_steps"``, ``"interrupted"`` (Ctrl-C), ``"safety"`` (a :class:`SafetyViolation`),
            ``"stopped"`` (``should_stop`` returned true) or ``"error"`` (re-raised after stopping the arm).
        error: the exception that ended the run, if any.
        overruns: ticks that took longer than the period.
        modified_commands: commands the safety filter changed.
        chunks: chunks that arrived (asynchronous inference).
        starved_ticks: ticks that waited for a prediction (asynchronous inference; the first one always does).
    """

    steps: int = 0
    reason: str = ""
    error: BaseException | None = None
    overruns: int = 0
    modified_commands: int = 0
    tick_seconds: list[float] = field(default_factory=list)
    chunks: int = 0
    starved_ticks: int = 0


class ControlLoop:
    """Runs a policy on arms and cameras at a fixed rate.

    Args:
        arms: one :class:`~raven.real.protocols.Arm` or a mapping ``robot name -> Arm`` (names as the policy's).
        cameras: ``camera name -> Camera`` (names as the policy's).
        policy: an object with ``reset()`` and ``select_action(obs) -> {robot: {target_pos, target_quat_wxyz,
            gripper}}`` (:class:`raven.policy.RavenPolicy`).
        safety: the :class:`~raven.real.safety.SafetyFilter`.
        rate_hz: ticks per second.
        n_action_steps: the steps of each predicted chunk the policy must execute before predicting again; checked
            against the policy's own ``n_action_steps`` (build the policy with it, e.g.
            ``load_policy(path, n_action_steps=8)``); ``None`` skips the check.
        max_steps: stop after this many ticks (``None``: run until interrupted).
        dry_run: run everything but never command the arms (check a new setup first).
        on_step: called with a :class:`StepInfo` after every tick.
        should_stop: polled before every tick; true ends the run.
        clock: monotonic clock in seconds (the cameras' timestamps must use the same clock).
        sleep: sleep function.
        inference: synchronous (default) or asynchronous chunk inference and its blending
            (:class:`~raven.real.async_inference.InferenceSettings`); the asynchronous mode needs the policy's
            ``observe`` / ``history_batch`` / ``predict_chunk``.
    """

    def __init__(
        self,
        arms: Arm | Mapping[str, Arm],
        cameras: Mapping[str, Camera],
        policy: Any,
        safety: SafetyFilter,
        *,
        rate_hz: float = 5.0,
        n_action_steps: int | None = 8,
        max_steps: int | None = None,
        dry_run: bool = False,
        on_step: Callable[[StepInfo], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        inference: InferenceSettings | None = None,
    ) -> None:
        if isinstance(arms, Mapping):
            self.arms = dict(arms)
        else:
            self.arms = {arms.name: arms}
        if not self.arms:
            raise ValueError("arms must hold at least one arm")
        if not isinstance(cameras, Mapping) or not cameras:
            raise ValueError("cameras must be a non-empty mapping of camera name -> Camera")
        for name, arm in self.arms.items():
            if not isinstance(arm, Arm):
                raise TypeError(f"arms[{name!r}] does not implement the Arm protocol: {type(arm).__name__}")
        for name, cam in cameras.items():
            if not isinstance(cam, Camera):
                raise TypeError(f"cameras[{name!r}] does not implement the Camera protocol: {type(cam).__name__}")
        if not (hasattr(policy, "select_action") and hasattr(policy, "reset")):
            raise TypeError(f"policy must have reset() and select_action(obs), got {type(policy).__name__}")
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 0):
            raise ValueError(f"max_steps must be a non-negative int or None, got {max_steps!r}")
        own = getattr(policy, "n_action_steps", None)
        if n_action_steps is not None and own is not None and int(own) != int(n_action_steps):
            raise ValueError(
                f"n_action_steps: the loop is configured for {n_action_steps} steps per chunk but the policy executes "
                f"{own}; build the policy with n_action_steps={n_action_steps}"
            )
        if not isinstance(safety, SafetyFilter):
            raise TypeError(f"safety must be a SafetyFilter, got {type(safety).__name__}")
        self.cameras = dict(cameras)
        self.policy, self.safety = policy, safety
        self.period = 1.0 / float(rate_hz)
        self.max_steps, self.dry_run = max_steps, bool(dry_run)
        self.on_step, self.should_stop = on_step, should_stop
        self.clock, self.sleep = clock, sleep
        self.inference = inference or InferenceSettings()
        own_steps = int(n_action_steps if n_action_steps is not None else (own or 8))
        self.actions = make_action_source(policy, self.inference, period=self.period, n_action_steps=own_steps,
                                          clock=clock)

    # ------------------------------------------------------------------------------------------------- one tick

    def observe(self) -> tuple[dict[str, Any], dict[str, ArmState]]:
        """Grab frames and arm states, check the frames, build the observation."""
        frames = grab_frames(self.cameras)
        states = {name: arm.read_state() for name, arm in self.arms.items()}
        now = self.clock()
        self.safety.check_frames(frames, now)
        self.safety.check_arm_states(states, now)
        return build_observation(frames, states), states

    def step(self, index: int) -> StepInfo:
        """One tick: observe, run the policy, filter and send the commands."""
        obs, states = self.observe()
        t0 = self.clock()
        action, chunk = self.actions.next_action(obs, index)
        policy_seconds = self.clock() - t0
        if not isinstance(action, Mapping):
            raise SafetyViolation(f"the policy returned {type(action).__name__}, expected a dict per robot")
        missing = [name for name in self.arms if name not in action]
        if missing:
            raise SafetyViolation(f"the policy returned no action for robots {missing} (got {sorted(action)})")
        commands, reports = {}, {}
        for name, arm in self.arms.items():
            try:
                requested = ArmCommand.from_action(action[name])
            except ValueError as exc:
                raise SafetyViolation(f"invalid action for {name!r}: {exc}") from exc
            commands[name], reports[name] = self.safety.filter(requested, states[name])
        # all arms' commands are computed before any is sent: an invalid action for one arm moves none
        if not self.dry_run:
            for name, arm in self.arms.items():
                arm.command(commands[name])
        return StepInfo(index=index, time=t0, obs=obs, action=dict(action), commands=commands, reports=reports,
                        policy_seconds=policy_seconds, chunk=chunk)

    # ------------------------------------------------------------------------------------------------- the loop

    def warm_up(self) -> float:
        """One prediction from the current observation, discarded, then ``policy.reset()``: a policy whose first call
        is slow (a compiled inference path compiles then) pays it here instead of in the first tick. Nothing is
        commanded. Returns the prediction's seconds."""
        obs, _ = self.observe()
        t0 = self.clock()
        self.policy.select_action(obs)
        seconds = self.clock() - t0
        self.policy.reset()
        return seconds

    def stop_arms(self) -> None:
        """``stop()`` every arm; errors are logged and the remaining arms still stopped."""
        for name, arm in self.arms.items():
            try:
                arm.stop()
            except Exception as exc:  # keep stopping the others
                log.error("stopping arm %s failed: %s", name, exc)

    def run(self) -> LoopResult:
        """Run until ``max_steps``, Ctrl-C, a safety violation or an error; the arms are stopped in every case.

        Raises:
            Exception: any error other than :class:`SafetyViolation` and ``KeyboardInterrupt``, after the arms
                were stopped.
        """
        result = LoopResult()
        self.actions.reset()
        next_tick = self.clock()
        try:
            while self.max_steps is None or result.steps < self.max_steps:
                if self.should_stop is not None and self.should_stop():
                    result.reason = "stopped"
                    break
                start = self.clock()
                info = self.step(result.steps)
                result.steps += 1
                result.modified_commands += sum(r.modified for r in info.reports.values())
                if info.chunk is not None:
                    result.chunks += info.chunk.new_chunk
                    result.starved_ticks += info.chunk.starved
                info.tick_seconds = self.clock() - start
                result.tick_seconds.append(info.tick_seconds)
                if self.on_step is not None:
                    self.on_step(info)
                next_tick += self.period
                delay = next_tick - self.clock()
                if delay > 0:
                    self.sleep(delay)
                else:
                    result.overruns += 1
                    next_tick = self.clock()
            else:
                result.reason = "max_steps"
        except KeyboardInterrupt:
            result.reason = "interrupted"
            log.warning("interrupted: stopping the arms")
        except SafetyViolation as exc:
            result.reason, result.error = "safety", exc
            log.error("safety stop: %s", exc)
        except BaseException as exc:
            result.reason, result.error = "error", exc
            raise
        finally:
            self.stop_arms()
            self.actions.close()
        return result
