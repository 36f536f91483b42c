"""Records teleoperated demonstrations into the RAVEN dataset format (:class:`raven.data.DatasetWriter`).

At every tick (5 Hz by default) the recorder grabs synchronised frames and the arm's state (checked like in
deployment), reads the teleoperation device, turns its command into the next absolute target
(:func:`~raven.real.teleop.apply_teleop`), passes it through the safety filter, sends it to the arm and appends
``(observation, commanded target)`` to the episode: the observation carries every camera's intrinsics, distortion
and camera-to-world extrinsics of that very frame, so a wrist camera's moving pose is recorded step by step.

Episodes are streamed to a hidden temporary file and renamed into the dataset when finished
(:meth:`raven.data.DatasetWriter.record_episode`): an interrupted recording (Ctrl-C, a crash, a stale camera)
keeps every finished episode and drops only the unfinished one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .control_loop import build_observation, grab_frames
from .protocols import Arm, ArmCommand, Camera, Teleop
from .safety import SafetyFilter, SafetyViolation
from .teleop import apply_teleop

__all__ = ["DemoRecorder", "RecordingResult"]

log = logging.getLogger(__name__)


@dataclass
class RecordingResult:
    """How a recording session ended.

    Attributes:
        episodes: dataset indices of the episodes written in this session.
        discarded: episodes dropped (``discard`` event, or unfinished when the session ended).
        reason: ``"done"`` (``num_episodes`` recorded), ``"quit"``, ``"interrupted"`` or ``"safety"``.
        error: the :class:`SafetyViolation` that ended the session, if any.
    """

    episodes: list[int] = field(default_factory=list)
    discarded: int = 0
    reason: str = ""
    error: BaseException | None = None


class _Discarded(Exception):
    """Internal: leaves the episode's ``with`` block so the writer drops it."""


class DemoRecorder:
    """Teleoperation -> safety filter -> arm, recorded step by step.

    Args:
        arm: the :class:`~raven.real.protocols.Arm`.
        cameras: ``camera name -> Camera``.
        teleop: the :class:`~raven.real.protocols.Teleop` device.
        writer: a :class:`raven.data.DatasetWriter` (its ``meta`` names the task and the control frequency).
        safety: the :class:`~raven.real.safety.SafetyFilter`.
        rate_hz: ticks per second (the dataset's control frequency).
        max_episode_steps: an episode ends (and is kept) after this many steps.
        wait_for_start: wait for a ``"start"`` event before each episode (the arm holds still meanwhile).
        metadata: added to every episode's metadata (operator, task variant, calibration file, ...).
        on_step: called after each recorded step with ``(episode step, obs, action)``.
        clock: monotonic clock in seconds (the cameras' clock).
        sleep: sleep function.
    """

    def __init__(
        self,
        arm: Arm,
        cameras: Mapping[str, Camera],
        teleop: Teleop,
        writer: Any,
        safety: SafetyFilter,
        *,
        rate_hz: float = 5.0,
        max_episode_steps: int = 1000,
        wait_for_start: bool = True,
        metadata: Mapping[str, Any] | None = None,
        on_step: Callable[[int, dict[str, Any], dict[str, Any]], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not isinstance(arm, Arm):
            raise TypeError(f"arm does not implement the Arm protocol: {type(arm).__name__}")
        if not isinstance(teleop, Teleop):
            raise TypeError(f"teleop does not implement the Teleop protocol: {type(teleop).__name__}")
        if not isinstance(cameras, Mapping) or not cameras:
            raise ValueError("cameras must be a non-empty mapping of camera name -> Camera")
        if not hasattr(writer, "record_episode"):
            raise TypeError(f"writer must be a raven.data.DatasetWriter, got {type(writer).__name__}")
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if not (isinstance(max_episode_steps, int) and max_episode_steps > 0):
            raise ValueError(f"max_episode_steps must be a positive int, got {max_episode_steps!r}")
        self.arm, self.cameras, self.teleop, self.writer, self.safety = arm, dict(cameras), teleop, writer, safety
        self.period = 1.0 / float(rate_hz)
        self.max_episode_steps, self.wait_for_start = max_episode_steps, bool(wait_for_start)
        self.metadata = dict(metadata or {})
        self.on_step, self.clock, self.sleep = on_step, clock, sleep
        self._quit = False
        self._recording = False

    def _tick_sleep(self, next_tick: float) -> float:
        next_tick += self.period
        delay = next_tick - self.clock()
        if delay > 0:
            self.sleep(delay)
            return next_tick
        return self.clock()

    def _wait_for_start(self) -> bool:
        """Poll the device until ``start`` (True) or ``quit`` (False); the arm is not commanded meanwhile."""
        log.info("waiting for 'start' (Enter on the keyboard, the right SpaceMouse button)")
        next_tick = self.clock()
        while True:
            events = self.teleop.read().events
            if "quit" in events:
                return False
            if "start" in events:
                return True
            next_tick = self._tick_sleep(next_tick)

    def record_episode(self, metadata: Mapping[str, Any] | None = None) -> int | None:
        """Record one episode until ``stop`` (kept), ``discard``/``quit`` (dropped) or ``max_episode_steps`` (kept).

        Returns:
            The episode's index in the dataset, or ``None`` when it was dropped.
        """
        meta = {**self.metadata, **dict(metadata or {}), "success": False, "source": "teleoperation"}
        name = self.arm.name
        state = self.arm.read_state()
        # start from where the arm is; keep a real gripper's opening (one normalised value), else open
        grip_state = np.asarray(state.gripper, dtype=np.float64).reshape(-1)
        gripper = float(np.clip(grip_state[0], -1.0, 1.0)) if grip_state.shape == (1,) else -1.0
        target = state.pose
        self._recording = True
        try:
            with self.writer.record_episode(meta) as rec:
                next_tick = self.clock()
                while rec.num_steps < self.max_episode_steps:
                    frames = grab_frames(self.cameras)
                    state = self.arm.read_state()
                    self.safety.check_frames(frames, self.clock())
                    obs = build_observation(frames, {name: state})
                    command = self.teleop.read()
                    if "quit" in command.events:
                        self._quit = True
                        raise _Discarded
                    if "discard" in command.events:
                        raise _Discarded
                    if "success" in command.events:
                        rec.metadata["success"] = True
                    target, gripper = apply_teleop(command, target, gripper)
                    safe, _ = self.safety.filter(ArmCommand(pose=target, gripper=gripper), state)
                    target, gripper = safe.pose, safe.gripper  # never integrate beyond what the filter allows
                    self.arm.command(safe)
                    action = {name: safe.to_action()}
                    rec.add_step(obs, action)
                    if self.on_step is not None:
                        self.on_step(rec.num_steps - 1, obs, action)
                    if "stop" in command.events:
                        break
                    next_tick = self._tick_sleep(next_tick)
                if rec.num_steps == 0:
                    raise _Discarded
        except _Discarded:
            self._recording = False
            log.info("episode discarded")
            return None
        finally:
            self.arm.stop()
        self._recording = False
        log.info("episode %s recorded (%d steps)", rec.index, rec.num_steps)
        return rec.index

    def run(self, num_episodes: int | None = None) -> RecordingResult:
        """Record episodes until ``num_episodes`` are kept, ``quit``, Ctrl-C or a safety violation.

        Every kept episode is on disk the moment it ends; an unfinished one is dropped. The arm is stopped in
        every case.
        """
        if num_episodes is not None and not (isinstance(num_episodes, int) and num_episodes > 0):
            raise ValueError(f"num_episodes must be a positive int or None, got {num_episodes!r}")
        result = RecordingResult()
        self._quit = self._recording = False
        try:
            while num_episodes is None or len(result.episodes) < num_episodes:
                if self.wait_for_start and not self._wait_for_start():
                    result.reason = "quit"
                    break
                index = self.record_episode()
                if index is None:
                    result.discarded += 1
                else:
                    result.episodes.append(index)
                if self._quit:
                    result.reason = "quit"
                    break
            else:
                result.reason = "done"
        except KeyboardInterrupt:
            result.reason = "interrupted"
            result.discarded += int(self._recording)
            log.warning("interrupted: the unfinished episode is dropped, %d kept", len(result.episodes))
        except SafetyViolation as exc:
            result.reason, result.error = "safety", exc
            result.discarded += int(self._recording)
            log.error("safety stop: %s (the unfinished episode is dropped)", exc)
        finally:
            self.arm.stop()
        return result
