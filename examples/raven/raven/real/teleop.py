"""Teleoperation devices for recording demonstrations: keyboard, SpaceMouse, a GELLO-style leader arm, a script.

Every device implements :class:`~raven.real.protocols.Teleop`: :meth:`read` returns a
:class:`~raven.real.protocols.TeleopCommand` with what the operator did since the last call (a world-frame
delta of the target pose, or an absolute target, a gripper command and discrete events). :func:`apply_teleop`
turns a command into the next absolute target; the recorder then sends it through the safety filter.

Events: ``"start"`` (begin an episode), ``"stop"`` (end it and keep it), ``"discard"`` (end it and drop it),
``"success"`` (mark it successful), ``"quit"`` (end the session; an unfinished episode is dropped).
"""

from __future__ import annotations

import os
import select
import sys
from collections.abc import Iterable, Iterator
from typing import IO, Any, Protocol, runtime_checkable

import numpy as np
from scipy.spatial.transform import Rotation

from geotok.groups import SE3

from .protocols import TeleopCommand, _ContextManager, pose_from_matrix, pose_to_matrix

__all__ = [
    "CombinedTeleop",
    "KEYMAP",
    "KeyboardTeleop",
    "LeaderArm",
    "LeaderArmTeleop",
    "ScriptedTeleop",
    "SpaceMouseTeleop",
    "apply_teleop",
]

EVENTS = frozenset({"start", "stop", "discard", "success", "quit"})


def apply_teleop(command: TeleopCommand, target: SE3, gripper: float) -> tuple[SE3, float]:
    """The next absolute target from the current one and a teleop command.

    A delta command translates the target by ``delta_pos`` and rotates it by ``delta_rotvec`` about its own
    position, both in the world frame: ``R' = exp(delta_rotvec) R``, ``p' = p + delta_pos``.

    Args:
        command: the device's reading.
        target: the current TCP target, TCP-to-world.
        gripper: the current gripper command.

    Returns:
        ``(new target, new gripper command)``.
    """
    if command.absolute_pose is not None:
        new = command.absolute_pose
    else:
        m = pose_to_matrix(target)
        dp = np.asarray(command.delta_pos, dtype=np.float64).reshape(3)
        dr = np.asarray(command.delta_rotvec, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(dp)) and np.all(np.isfinite(dr))):
            raise ValueError(f"teleop deltas must be finite, got {dp.tolist()} and {dr.tolist()}")
        out = np.eye(4)
        out[:3, :3] = Rotation.from_rotvec(dr).as_matrix() @ m[:3, :3]
        out[:3, 3] = m[:3, 3] + dp
        new = pose_from_matrix(out)
    return new, gripper if command.gripper is None else float(np.clip(command.gripper, -1.0, 1.0))


class ScriptedTeleop(_ContextManager):
    """Replays a list of commands, one per :meth:`read`; afterwards returns ``final`` events once, then nothing.

    Args:
        commands: the commands to replay.
        final: events sent after the script ends (default ``{"stop"}``).
    """

    def __init__(self, commands: Iterable[TeleopCommand], final: Iterable[str] = ("stop",)) -> None:
        self._commands: Iterator[TeleopCommand] = iter(list(commands))
        self._final = frozenset(final)
        unknown = self._final - EVENTS
        if unknown:
            raise ValueError(f"final: unknown events {sorted(unknown)}; known: {sorted(EVENTS)}")
        self.reads = 0

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def read(self) -> TeleopCommand:
        self.reads += 1
        try:
            return next(self._commands)
        except StopIteration:
            final, self._final = self._final, frozenset()
            return TeleopCommand(events=final)


#: key -> (kind, value): kinds "pos" (axis index, sign), "rot" (axis index, sign), "gripper", "event"
KEYMAP: dict[str, tuple[str, Any]] = {
    "w": ("pos", (0, +1)), "s": ("pos", (0, -1)),
    "a": ("pos", (1, +1)), "d": ("pos", (1, -1)),
    "r": ("pos", (2, +1)), "f": ("pos", (2, -1)),
    "i": ("rot", (0, +1)), "k": ("rot", (0, -1)),
    "j": ("rot", (1, +1)), "l": ("rot", (1, -1)),
    "u": ("rot", (2, +1)), "o": ("rot", (2, -1)),
    " ": ("gripper", None),
    "\n": ("event", "toggle"), "\r": ("event", "toggle"),
    "x": ("event", "discard"), "\x7f": ("event", "discard"),
    "y": ("event", "success"),
    "q": ("event", "quit"), "\x1b": ("event", "quit"),
}


class KeyboardTeleop(_ContextManager):
    """Keyboard teleoperation in a terminal (no window system, no extra package).

    Keys (each press moves the target one step, in the world frame): ``w``/``s`` +x/-x, ``a``/``d`` +y/-y,
    ``r``/``f`` +z/-z, ``i``/``k`` roll, ``j``/``l`` pitch, ``u``/``o`` yaw; space toggles the gripper;
    Enter starts / stops (keeps) an episode; ``x`` or Backspace discards it; ``y`` marks it a success;
    ``q`` or Esc quits.

    Args:
        stream: where keys come from (default ``sys.stdin``); a terminal is switched to cbreak mode while
            connected; any file object with a ``fileno`` works (a pipe in tests).
        translation_step: metres per key press.
        rotation_step: radians per key press.
        max_steps_per_read: presses counted per axis and read (key repeat is ~30 Hz; the loop runs at 5 Hz).
    """

    def __init__(
        self,
        stream: IO[str] | None = None,
        *,
        translation_step: float = 0.01,
        rotation_step: float = 0.05,
        max_steps_per_read: int = 6,
    ) -> None:
        if not translation_step > 0 or not rotation_step > 0:
            raise ValueError(f"steps must be positive, got {translation_step} and {rotation_step}")
        self.stream = stream
        self.translation_step, self.rotation_step = float(translation_step), float(rotation_step)
        self.max_steps = int(max_steps_per_read)
        self._fd: int | None = None
        self._saved: Any = None
        self._gripper = -1.0
        self._recording = False

    def connect(self) -> None:
        if self._fd is not None:
            return
        stream = self.stream if self.stream is not None else sys.stdin
        self._fd = stream.fileno()
        if os.isatty(self._fd):
            import termios
            import tty

            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)

    def close(self) -> None:
        if self._fd is not None and self._saved is not None:
            import termios

            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
        self._fd, self._saved = None, None

    def _pending(self) -> str:
        assert self._fd is not None
        chars = []
        while select.select([self._fd], [], [], 0)[0]:
            data = os.read(self._fd, 1024)
            if not data:
                break
            chars.append(data.decode("utf-8", errors="ignore"))
        return "".join(chars)

    def read(self) -> TeleopCommand:
        if self._fd is None:
            raise RuntimeError("KeyboardTeleop is not connected: call connect() first")
        return self.parse(self._pending())

    def parse(self, keys: str) -> TeleopCommand:
        """The command for a string of key presses (public for tests and custom key sources)."""
        pos, rot = np.zeros(3), np.zeros(3)
        gripper, events = None, set()
        for ch in keys:
            entry = KEYMAP.get(ch if ch in KEYMAP else ch.lower())
            if entry is None:
                continue
            kind, value = entry
            if kind == "pos":
                pos[value[0]] += value[1]
            elif kind == "rot":
                rot[value[0]] += value[1]
            elif kind == "gripper":
                self._gripper = -self._gripper
                gripper = self._gripper
            elif value == "toggle":
                events.add("stop" if self._recording else "start")
                self._recording = not self._recording
            else:
                if value in ("discard", "quit"):
                    self._recording = False
                events.add(value)
        pos = np.clip(pos, -self.max_steps, self.max_steps) * self.translation_step
        rot = np.clip(rot, -self.max_steps, self.max_steps) * self.rotation_step
        return TeleopCommand(delta_pos=pos, delta_rotvec=rot, gripper=gripper, events=frozenset(events))


class SpaceMouseTeleop(_ContextManager):
    """A 3Dconnexion SpaceMouse through ``pyspacemouse`` (``pip install pyspacemouse``; needs ``libhidapi``).

    Full deflection moves the target by ``translation_scale`` metres and ``rotation_scale`` radians per read
    (per control step). The device's axes are mapped to the world frame with ``device_to_world`` (3x3; the default
    suits an operator facing the robot along -x).

    Buttons: the left button toggles the gripper, the right button starts / stops (keeps) an episode.

    Args:
        translation_scale: metres per read at full deflection.
        rotation_scale: radians per read at full deflection.
        deadzone: deflections below this (of 1) count as zero.
        device_to_world: (3, 3) rotation of the device axes into the world frame.
        module: a ``pyspacemouse``-like module to use instead of importing it (tests).
    """

    def __init__(
        self,
        *,
        translation_scale: float = 0.02,
        rotation_scale: float = 0.1,
        deadzone: float = 0.05,
        device_to_world: Any = None,
        module: Any = None,
    ) -> None:
        self.translation_scale, self.rotation_scale = float(translation_scale), float(rotation_scale)
        if not 0 <= deadzone < 1:
            raise ValueError(f"deadzone must be in [0, 1), got {deadzone}")
        self.deadzone = float(deadzone)
        m = np.eye(3) if device_to_world is None else np.asarray(device_to_world, dtype=np.float64)
        if m.shape != (3, 3) or not np.allclose(m.T @ m, np.eye(3), atol=1e-6):
            raise ValueError(f"device_to_world must be a (3, 3) rotation, got {device_to_world!r}")
        self.device_to_world = m
        self._module = module
        self._sm: Any = None
        self._buttons: tuple[int, ...] = ()
        self._gripper = -1.0
        self._recording = False

    def connect(self) -> None:
        if self._sm is not None:
            return
        if self._module is None:
            try:
                import pyspacemouse
            except ImportError as exc:
                raise ImportError(
                    "SpaceMouse teleoperation needs 'pyspacemouse' (pip install pyspacemouse) and the system library "
                    f"hidapi (apt-get install libhidapi-dev): {exc}"
                ) from exc
            self._module = pyspacemouse
        if not self._module.open():
            raise ConnectionError("no SpaceMouse found (is it plugged in, and readable: udev rules for hidraw?)")
        self._sm = self._module

    def close(self) -> None:
        if self._sm is not None:
            try:
                self._sm.close()
            finally:
                self._sm = None

    def _dz(self, v: np.ndarray) -> np.ndarray:
        v = np.clip(v, -1.0, 1.0)
        return np.where(np.abs(v) < self.deadzone, 0.0, v)

    def read(self) -> TeleopCommand:
        if self._sm is None:
            raise RuntimeError("SpaceMouseTeleop is not connected: call connect() first")
        state = self._sm.read()
        pos = self._dz(np.array([state.x, state.y, state.z], dtype=np.float64))
        rot = self._dz(np.array([state.roll, state.pitch, state.yaw], dtype=np.float64))
        buttons = tuple(int(b) for b in (getattr(state, "buttons", None) or getattr(state, "button", None) or ()))
        pressed = [i for i, b in enumerate(buttons) if b and (i >= len(self._buttons) or not self._buttons[i])]
        self._buttons = buttons
        gripper, events = None, set()
        if 0 in pressed:
            self._gripper = -self._gripper
            gripper = self._gripper
        if 1 in pressed:
            events.add("stop" if self._recording else "start")
            self._recording = not self._recording
        return TeleopCommand(
            delta_pos=self.device_to_world @ pos * self.translation_scale,
            delta_rotvec=self.device_to_world @ rot * self.rotation_scale,
            gripper=gripper,
            events=frozenset(events),
        )


@runtime_checkable
class LeaderArm(Protocol):
    """A GELLO-style leader arm: a passive, kinematically similar arm the operator moves by hand.

    Implement this for your leader (e.g. over Dynamixel servos) and wrap it in :class:`LeaderArmTeleop`.
    """

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def read_tcp_pose(self) -> Any:
        """The leader's TCP pose in its own base frame (forward kinematics of its joint angles): (4, 4) or SE3."""
        ...

    def read_gripper(self) -> float:
        """The leader's trigger: ``-1`` open .. ``+1`` closed."""
        ...


class LeaderArmTeleop(_ContextManager):
    """Absolute targets from a :class:`LeaderArm`: ``target = leader_base_to_world @ leader TCP``.

    The follower tracks the leader through the safety filter's per-step limits, so an offset at the start is
    closed at the limited speed. Episode events come from another device (``events``, e.g. a
    :class:`KeyboardTeleop` or a foot pedal).

    Args:
        leader: the leader arm.
        leader_base_to_world: (4, 4) where the leader's base frame sits in the world (usually the follower's base).
        events: a :class:`~raven.real.protocols.Teleop` whose events (only) are used.
    """

    def __init__(self, leader: LeaderArm, leader_base_to_world: Any = None, events: Any = None) -> None:
        if not isinstance(leader, LeaderArm):
            raise TypeError(
                f"leader must implement LeaderArm (read_tcp_pose, read_gripper), got {type(leader).__name__}"
            )
        self.leader = leader
        self.base = pose_to_matrix(pose_from_matrix(np.eye(4) if leader_base_to_world is None else leader_base_to_world,
                                                    name="leader_base_to_world"))
        self.events = events

    def connect(self) -> None:
        self.leader.connect()
        if self.events is not None:
            self.events.connect()

    def close(self) -> None:
        try:
            self.leader.close()
        finally:
            if self.events is not None:
                self.events.close()

    def read(self) -> TeleopCommand:
        tcp = self.leader.read_tcp_pose()
        tcp_m = pose_to_matrix(tcp) if isinstance(tcp, SE3) else np.asarray(tcp, dtype=np.float64)
        pose = pose_from_matrix(self.base @ tcp_m, name="leader TCP pose")
        events = self.events.read().events if self.events is not None else frozenset()
        return TeleopCommand(absolute_pose=pose, gripper=float(self.leader.read_gripper()), events=events)


class CombinedTeleop(_ContextManager):
    """Motion from one device, events from another (e.g. a SpaceMouse for motion and the keyboard for events)."""

    def __init__(self, motion: Any, events: Any) -> None:
        self.motion, self.events = motion, events

    def connect(self) -> None:
        self.motion.connect()
        self.events.connect()

    def close(self) -> None:
        try:
            self.motion.close()
        finally:
            self.events.close()

    def read(self) -> TeleopCommand:
        m = self.motion.read()
        e = self.events.read()
        return TeleopCommand(delta_pos=m.delta_pos, delta_rotvec=m.delta_rotvec, absolute_pose=m.absolute_pose,
                             gripper=m.gripper if m.gripper is not None else e.gripper, events=m.events | e.events)

