"""Robotiq 2F-85 / 2F-140 gripper over the UR controller's Robotiq URCap socket (port 63352).

The URCap exposes the gripper's registers as a line-based text protocol on the robot's IP:

- ``SET VAR value [VAR value ...]\\n`` -> ``ack``
- ``GET VAR\\n`` -> ``VAR value``

Registers used here: ``ACT`` (activate), ``GTO`` (go to the requested position), ``POS`` (requested position
0..255, ``GET POS`` returns the *actual* position), ``SPE`` (speed 0..255), ``FOR`` (force 0..255), ``STA`` (status:
0 reset, 1 activating, 3 active), ``OBJ`` (0 moving, 1/2 object detected, 3 at the requested position), ``FLT``
(fault), ``PRE`` (echo of the requested position).

Position 0 is fully open, 255 fully closed; :meth:`RobotiqGripper.command` maps robosuite's ``-1`` (open) .. ``+1``
(closed) onto the calibrated range ``[open_position, closed_position]``.
"""

from __future__ import annotations

import socket
import threading
import time
from types import TracebackType
from typing import Any

__all__ = ["RobotiqError", "RobotiqGripper"]


class RobotiqError(RuntimeError):
    """The gripper did not answer as the URCap protocol says, or did not activate."""


def _byte(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number in [0, 255], got {type(value).__name__}")
    v = int(round(value))
    if not 0 <= v <= 255:
        raise ValueError(f"{name} must be in [0, 255], got {value}")
    return v


class RobotiqGripper:
    """A Robotiq gripper behind the URCap socket.

    Args:
        host: the UR controller's IP address or host name.
        port: the URCap's port (63352).
        timeout: socket timeout in seconds.
        speed: default speed 0..255.
        force: default force 0..255.
        open_position: the register value of the open gripper (0 unless calibrated otherwise).
        closed_position: the register value of the closed gripper (255 unless calibrated otherwise).
    """

    def __init__(
        self,
        host: str,
        port: int = 63352,
        *,
        timeout: float = 2.0,
        speed: int = 255,
        force: int = 150,
        open_position: int = 0,
        closed_position: int = 255,
    ) -> None:
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be a non-empty host name or IP address, got {host!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise ValueError(f"port must be a TCP port number, got {port!r}")
        self.host, self.port, self.timeout = host, port, float(timeout)
        self.speed, self.force = _byte(speed, "speed"), _byte(force, "force")
        self.open_position = _byte(open_position, "open_position")
        self.closed_position = _byte(closed_position, "closed_position")
        if self.open_position >= self.closed_position:
            raise ValueError(
                f"open_position ({open_position}) must be below closed_position ({closed_position})"
            )
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._buffer = b""

    # ---------------------------------------------------------------------------------- connection

    def connect(self) -> None:
        """Open the socket (idempotent)."""
        if self._sock is not None:
            return
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        except OSError as exc:
            raise ConnectionError(
                f"cannot reach the Robotiq URCap at {self.host}:{self.port} ({exc}); is the URCap installed and the "
                "robot on?"
            ) from exc
        self._sock.settimeout(self.timeout)
        self._buffer = b""

    def close(self) -> None:
        """Close the socket (idempotent); the gripper keeps its last position."""
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def __enter__(self) -> RobotiqGripper:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ---------------------------------------------------------------------------------- protocol

    def _exchange(self, line: str) -> str:
        """Send one command line and return its reply line (without the newline)."""
        if self._sock is None:
            raise RobotiqError("the gripper is not connected: call connect() first")
        sock = self._sock
        with self._lock:
            sock.sendall(line.encode("ascii"))
            deadline = time.monotonic() + self.timeout
            while b"\n" not in self._buffer:
                # the URCap may end a reply without a newline: a complete-looking reply followed by silence is one
                quiet = bool(self._buffer) and self._complete(line, self._buffer)
                remaining = deadline - time.monotonic()
                if remaining <= 0 and not quiet:
                    raise RobotiqError(f"no reply from the gripper to {line.strip()!r} within {self.timeout} s")
                sock.settimeout(0.02 if quiet else remaining)
                try:
                    chunk = sock.recv(1024)
                except (socket.timeout, BlockingIOError):
                    if quiet:
                        break
                    raise RobotiqError(
                        f"no reply from the gripper to {line.strip()!r} within {self.timeout} s"
                    ) from None
                finally:
                    sock.settimeout(self.timeout)
                if not chunk:
                    self.close()
                    if quiet:
                        break
                    raise RobotiqError(f"the gripper closed the connection after {line.strip()!r}")
                self._buffer += chunk
            reply, _, self._buffer = self._buffer.partition(b"\n")
        return reply.decode("ascii", errors="replace").strip()

    @staticmethod
    def _complete(line: str, buffer: bytes) -> bool:
        text = buffer.decode("ascii", errors="replace").strip()
        if line.startswith("SET"):
            return text == "ack"
        parts = text.split()
        return len(parts) == 2 and parts[0] == line.split()[1] and parts[1].lstrip("-").isdigit()

    def set(self, **registers: int) -> None:
        """``SET`` one or more registers in one command (in the given order), e.g. ``set(POS=255, GTO=1)``."""
        if not registers:
            raise ValueError("set() needs at least one register")
        for name, value in registers.items():
            if not (name.isalpha() and name.isupper() and len(name) == 3):
                raise ValueError(f"register names are three capital letters, got {name!r}")
            _byte(value, name)
        line = "SET" + "".join(f" {k} {int(round(v))}" for k, v in registers.items()) + "\n"
        reply = self._exchange(line)
        if reply != "ack":
            raise RobotiqError(f"the gripper answered {reply!r} to {line.strip()!r} (expected 'ack')")

    def get(self, register: str) -> int:
        """``GET`` one register."""
        if not (isinstance(register, str) and register.isalpha() and register.isupper() and len(register) == 3):
            raise ValueError(f"register names are three capital letters, got {register!r}")
        reply = self._exchange(f"GET {register}\n")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != register:
            raise RobotiqError(f"the gripper answered {reply!r} to 'GET {register}' (expected '{register} <value>')")
        try:
            return int(parts[1])
        except ValueError:
            raise RobotiqError(f"the gripper answered {reply!r} to 'GET {register}': not an integer") from None

    # ---------------------------------------------------------------------------------- high level

    def is_active(self) -> bool:
        """Activated and ready (``STA == 3``)."""
        return self.get("STA") == 3

    def activate(self, *, timeout: float = 10.0, poll: float = 0.05) -> None:
        """Reset and activate the gripper (it opens and closes once), unless it is active already.

        Raises:
            RobotiqError: it did not reach ``STA == 3`` within ``timeout`` seconds.
        """
        if self.is_active():
            return
        self.set(ACT=0, ATR=0)
        deadline = time.monotonic() + timeout
        while not (self.get("ACT") == 0 and self.get("STA") == 0):
            if time.monotonic() > deadline:
                raise RobotiqError(f"the gripper did not reset within {timeout} s")
            time.sleep(poll)
        self.set(ACT=1)
        while not (self.get("ACT") == 1 and self.get("STA") == 3):
            if time.monotonic() > deadline:
                raise RobotiqError(f"the gripper did not activate within {timeout} s (fault {self.get('FLT')})")
            time.sleep(poll)

    def move(self, position: int, speed: int | None = None, force: int | None = None) -> int:
        """Start moving to ``position`` (0 open .. 255 closed); returns the position requested (non-blocking)."""
        pos = _byte(position, "position")
        self.set(POS=pos, SPE=_byte(self.speed if speed is None else speed, "speed"),
                 FOR=_byte(self.force if force is None else force, "force"), GTO=1)
        return pos

    def move_and_wait(self, position: int, *, timeout: float = 5.0, poll: float = 0.02) -> int:
        """Move to ``position`` and wait until the gripper stops (at the position or on an object); returns OBJ."""
        self.move(position)
        deadline = time.monotonic() + timeout
        while self.get("PRE") != position:
            if time.monotonic() > deadline:
                raise RobotiqError(f"the gripper did not take the position request {position} within {timeout} s")
            time.sleep(poll)
        while (obj := self.get("OBJ")) == 0:
            if time.monotonic() > deadline:
                raise RobotiqError(f"the gripper did not stop within {timeout} s")
            time.sleep(poll)
        return obj

    def get_position(self) -> int:
        """The actual position 0..255."""
        return self.get("POS")

    def object_detected(self) -> bool:
        """The fingers stopped on an object (``OBJ`` 1 while opening or 2 while closing)."""
        return self.get("OBJ") in (1, 2)

    def stop(self) -> None:
        """Stop the fingers where they are (``GTO = 0``)."""
        self.set(GTO=0)

    # ---------------------------------------------------------------------------------- normalised interface

    def to_register(self, value: float) -> int:
        """``-1`` (open) .. ``+1`` (closed) to a register position in ``[open_position, closed_position]``."""
        v = min(1.0, max(-1.0, float(value)))
        return int(round(self.open_position + (v + 1.0) / 2.0 * (self.closed_position - self.open_position)))

    def from_register(self, position: int) -> float:
        """A register position to ``-1`` (open) .. ``+1`` (closed)."""
        span = self.closed_position - self.open_position
        return max(-1.0, min(1.0, 2.0 * (position - self.open_position) / span - 1.0))

    def command(self, value: float) -> int:
        """Move to the normalised opening ``value`` (-1 open .. +1 closed); returns the register position."""
        return self.move(self.to_register(value))

    def normalized_position(self) -> float:
        """The actual opening in ``[-1 (open), +1 (closed)]``."""
        return self.from_register(self.get_position())
