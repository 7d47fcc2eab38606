"""A client for a Robotiq Hand-E on a UR controller, over the Robotiq URCap's socket server (TCP port 63352).

Wire format (ASCII): each request is one line ending in ``\\n``; ``SET VAR v [VAR v ...]`` answers ``ack``,
``GET VAR`` answers ``VAR v`` (``VAR ?`` while the gripper cannot be read, e.g. in an emergency stop). The
URCap writes each reply at once, with no guaranteed terminator: a reply is complete when it ends in a newline
or already has its full form (a trailing ``\\r\\n`` is accepted).

Units: positions are metres of opening *per finger* (0.0 closed .. ``stroke_m`` open), mapped linearly onto
the position register (0 open .. 255 closed) between the calibrated ``min_register`` (open) and
``max_register`` (closed). Speed and force are the raw 0-255 registers.

Threading: any method from any thread; one lock covers each request and its reply, so replies never cross.
Sequences (:meth:`~RobotiqGripper.activate`, ``wait_for_motion``, ``calibrate``) are not atomic.

Errors: bad arguments raise :class:`ValueError` before anything is sent. A wrong reply (not ``ack``, another
variable, not an integer), a timeout or a lost connection raises :class:`GripperError` naming what was sent
and what came back, and closes the connection (replies could no longer be paired): ``connect`` again.
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time
from collections.abc import Callable
from enum import IntEnum
from numbers import Integral, Real

from vlacell.robot.backends.base import BackendError

DEFAULT_PORT = 63352
STA_ACTIVE = 3
MIN_SEVERE_FAULT = 0x08  # FLT below this are "priority" faults (action delayed), not failures of activation


class GripperError(BackendError):
    """The gripper or its socket server failed: bad reply, timeout, lost connection, fault, not active."""


class ObjectStatus(IntEnum):
    """The OBJ register (meaningful while GTO is 1)."""

    MOVING = 0  # fingers moving towards the requested position
    STOPPED_OPENING = 1  # stopped by contact while opening
    GRIPPED = 2  # stopped by contact while closing: an object is held
    AT_TARGET = 3  # at the requested position, no object


def _u8(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or not 0 <= value <= 255:
        raise ValueError(f"{name} must be an integer in 0..255, got {value!r}")
    return int(value)


class RobotiqGripper:
    """Synchronous, thread-safe client. See the module docstring for units, threading and errors."""

    def __init__(
        self, stroke_m: float = 0.025, min_register: int = 0, max_register: int = 255, poll_s: float = 0.01
    ) -> None:
        """``stroke_m``: opening per finger when fully open (m); ``min/max_register``: the registers of fully
        open / closed (see :meth:`calibrate`); ``poll_s``: status polling period (s). ValueError if invalid."""
        if not (math.isfinite(stroke_m) and stroke_m > 0):
            raise ValueError(f"stroke_m must be a positive finite number of metres, got {stroke_m!r}")
        if not poll_s > 0:
            raise ValueError(f"poll_s must be positive, got {poll_s!r}")
        self.stroke_m, self.poll_s = stroke_m, poll_s
        self.set_calibration(min_register, max_register)
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._rx = b""
        self._requested: int | None = None

    # -- connection ----------------------------------------------------------------------------------------

    def connect(self, host: str, port: int = DEFAULT_PORT, timeout_s: float = 2.0) -> None:
        """Open the TCP connection; ``timeout_s`` bounds the connect and every later reply (s).
        Raises GripperError if the server cannot be reached; a previous connection is closed first."""
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s!r}")
        self.close()
        try:
            sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as exc:
            raise GripperError(f"cannot connect to the gripper server at {host}:{port}: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._sock, self._rx = sock, b""

    def close(self) -> None:
        """Close the connection (idempotent). The gripper keeps its state; it is not reset."""
        with self._lock:
            sock, self._sock, self._rx = self._sock, None, b""
        if sock is not None:
            sock.close()

    def _transact(self, request: str, var: str | None = None) -> bytes:
        """Send one request; return ``b"ack"`` (``var`` None) or the value in ``<var> <value>``."""
        with self._lock:
            sock = self._sock
            if sock is None:
                raise GripperError(f"not connected (request {request!r} not sent)")
            try:
                sock.sendall(request.encode("ascii") + b"\n")
                return self._read_reply(sock, request, var)
            except (GripperError, OSError) as exc:
                got, self._sock, self._rx = self._rx, None, b""
                sock.close()
                if isinstance(exc, GripperError):
                    raise
                why = f"no reply within {sock.gettimeout()} s" if isinstance(exc, TimeoutError) else str(exc)
                raise GripperError(f"{request!r} failed: {why} (received {got!r})") from exc

    def _read_reply(self, sock: socket.socket, request: str, var: str | None) -> bytes:
        head = b"ack" if var is None else var.encode("ascii") + b" "
        full = re.compile(b"ack" if var is None else re.escape(head) + rb"(\d{1,3}|\?)")
        expected = "ack" if var is None else f"{var} <0..255>"
        while True:
            body = self._rx.lstrip()
            line, newline, rest = body.partition(b"\n")
            reply = line.rstrip()
            if newline or full.fullmatch(reply) or not head.startswith(reply):
                break
            chunk = sock.recv(1024)
            if not chunk:
                raise GripperError(f"connection closed by the server after {request!r} (received {body!r})")
            self._rx += chunk
        match = full.fullmatch(reply)
        if match is None:
            raise GripperError(f"unexpected reply to {request!r}: {reply!r} (expected {expected!r})")
        if rest.strip():
            raise GripperError(f"unexpected extra data after the reply to {request!r}: {rest!r}")
        self._rx = b""
        return match[1] if var is not None else match[0]

    def _set(self, **values: int) -> None:
        """``SET`` the registers in the given order; expects ``ack``."""
        self._transact("SET " + " ".join(f"{k} {v}" for k, v in values.items()))

    def _get(self, var: str) -> int:
        """``GET`` one register; its value as an int in 0..255."""
        value = self._transact(f"GET {var}", var)
        if value == b"?":
            raise GripperError(f"'GET {var}' answered '?': the gripper cannot be read now (emergency stop?)")
        if int(value) > 255:
            raise GripperError(f"'GET {var}' answered {int(value)}, outside 0..255")
        return int(value)

    # -- state ---------------------------------------------------------------------------------------------

    def is_active(self) -> bool:
        """True when activation is complete (STA == 3). Raises GripperError."""
        return self._get("STA") == STA_ACTIVE

    def fault(self) -> int:
        """The FLT register (0 = no fault; see the Hand-E manual for codes). Raises GripperError."""
        return self._get("FLT")

    def object_status(self) -> ObjectStatus:
        """The OBJ register as :class:`ObjectStatus`. Raises GripperError."""
        value = self._get("OBJ")
        if value not in ObjectStatus._value2member_map_:
            raise GripperError(f"'GET OBJ' answered {value}, not an object status 0..3")
        return ObjectStatus(value)

    def position_register(self) -> int:
        """The measured position register (0 = open .. 255 = closed). Raises GripperError."""
        return self._get("POS")

    def position_m(self) -> float:
        """The measured opening per finger (m), clamped to ``[0, stroke_m]``. Raises GripperError."""
        return self.register_to_m(self.position_register())

    # -- mapping -------------------------------------------------------------------------------------------

    def set_calibration(self, min_register: int, max_register: int) -> None:
        """Set the registers of fully open / fully closed. Raises ValueError unless 0 <= min < max <= 255."""
        if _u8("min_register", min_register) >= _u8("max_register", max_register):
            raise ValueError(f"min_register {min_register} must be below max_register {max_register}")
        self.min_register, self.max_register = int(min_register), int(max_register)

    def m_to_register(self, position_m: float) -> int:
        """Opening per finger (m, 0..stroke_m) to its register. Raises ValueError (NaN, out of range)."""
        ok = isinstance(position_m, Real) and not isinstance(position_m, bool)
        if not (ok and 0.0 <= position_m <= self.stroke_m):  # NaN fails the comparison
            raise ValueError(f"position_m must be in [0, {self.stroke_m}] m, got {position_m!r}")
        span = self.max_register - self.min_register
        return round(self.max_register - float(position_m) / self.stroke_m * span)

    def register_to_m(self, register: int) -> float:
        """A position register to opening per finger (m), clamped to ``[0, stroke_m]``."""
        fraction = (self.max_register - register) / (self.max_register - self.min_register)
        return min(max(fraction, 0.0), 1.0) * self.stroke_m

    # -- commands ------------------------------------------------------------------------------------------

    def activate(self, timeout_s: float = 5.0) -> None:
        """Activate unless already active: reset (ACT 0) and wait for STA 0, then ACT 1 and wait for STA 3.
        Raises GripperError on a severe fault (FLT >= 0x08) or when ``timeout_s`` (s) runs out."""
        if self.is_active():
            return
        deadline = time.monotonic() + timeout_s
        self._set(ACT=0)
        self._set(GTO=0, ATR=0)
        self._wait(deadline, "reset (STA 0)", lambda: self._get("STA") == 0)
        self._set(ACT=1)

        def active() -> bool:
            if (flt := self.fault()) >= MIN_SEVERE_FAULT:
                raise GripperError(f"activation failed with fault FLT={flt:#04x}")
            return self.is_active()

        self._wait(deadline, "activation (STA 3)", active)

    def move(self, position_m: float, speed: int = 255, force: int = 150) -> int:
        """Start moving to ``position_m`` of opening per finger (m) and return the register requested; does
        not wait (see :meth:`wait_for_motion`). ValueError for bad arguments, GripperError from the wire."""
        return self.move_register(self.m_to_register(position_m), speed, force)

    def move_register(self, register: int, speed: int = 255, force: int = 150) -> int:
        """As :meth:`move`, with the raw position register (0..255)."""
        register = _u8("register", register)
        self._set(POS=register, SPE=_u8("speed", speed), FOR=_u8("force", force), GTO=1)
        self._requested = register
        return register

    def open(self, speed: int = 255, force: int = 150) -> int:
        """Start opening fully (``stroke_m``); returns the register requested."""
        return self.move(self.stroke_m, speed, force)

    def close_fingers(self, speed: int = 255, force: int = 150) -> int:
        """Start closing fully (0 m); an object in the way stops the fingers (:attr:`ObjectStatus.GRIPPED`)."""
        return self.move(0.0, speed, force)

    def wait_for_motion(self, timeout_s: float = 5.0) -> ObjectStatus:
        """Wait until the gripper echoes the last request (PRE) and stops; return how it stopped.
        Raises GripperError on timeout (s)."""
        deadline, requested = time.monotonic() + timeout_s, self._requested
        if requested is not None:
            self._wait(deadline, f"the request echo PRE {requested}", lambda: self._get("PRE") == requested)
        status = [ObjectStatus.MOVING]

        def stopped() -> bool:
            status[0] = self.object_status()
            return status[0] != ObjectStatus.MOVING

        self._wait(deadline, "end of motion", stopped)
        return status[0]

    def calibrate(self, speed: int = 64, force: int = 1, timeout_s: float = 10.0) -> tuple[int, int]:
        """Open, close and reopen fully (no object between the fingers!) and record the reached registers as
        the calibration; returns (min_register, max_register). Raises GripperError if an object stops it."""
        reached = []
        for register in (0, 255, 0):
            self.move_register(register, speed, force)
            if (status := self.wait_for_motion(timeout_s)) != ObjectStatus.AT_TARGET:
                raise GripperError(f"calibration: moving to {register} ended {status.name}, not AT_TARGET")
            reached.append(self.position_register())
        self.set_calibration(reached[2], reached[1])
        return self.min_register, self.max_register

    def _wait(self, deadline: float, what: str, done: Callable[[], bool]) -> None:
        while not done():
            if time.monotonic() >= deadline:
                raise GripperError(
                    f"timed out waiting for {what} (STA {self._get('STA')}, FLT {self.fault()})"
                )
            time.sleep(self.poll_s)
