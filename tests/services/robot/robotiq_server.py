"""A simulated Robotiq Hand-E behind a real TCP server speaking the URCap socket protocol (port 63352's).

Test code only. Requests are ASCII lines ``SET VAR v [VAR v ...]`` (answered ``ack``) and ``GET VAR``
(answered ``VAR v``); replies carry ``terminator`` (none by default, as the URCap's ``ack`` arrives bare).

Simulated behaviour, from the Hand-E register map:

- ``SET ACT 0`` resets (STA 0, faults cleared, motion stopped); ``SET ACT 1`` activates: STA 1 for
  ``activation_s``, then STA 3 (or, with ``activation_fault`` set, FLT = that code and STA stays 1).
- With GTO 1, a new POS request is latched into PRE and the fingers move towards it (clipped to the
  mechanical limits ``open_limit`` .. ``closed_limit``) at ``min_rate`` .. ``max_rate`` registers/s scaled by
  SPE; OBJ is 0 while moving and 3 on arrival. A go-to while not activated sets FLT 0x07 (0x05 while
  activating) and nothing moves. OBJ reads 0 while GTO is 0 (the manual says to ignore it then).
- ``object_at``: closing through that register stops there with OBJ 2; ``inner_object_at``: opening through
  it stops there with OBJ 1.
- ``fault_mode`` corrupts every reply until cleared (see :data:`FaultMode`); ``reply_delay_s`` delays
  each reply. ``commands`` logs every line received, ``overlaps`` counts requests that arrived before the
  previous reply was sent (a client that does not serialise its requests).

Invalid requests (unknown variable, bad value) are answered ``err``: what the real URCap does then is not
documented in the sources checked, and the client under test never sends them.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Literal

FaultMode = Literal["garbage", "silent", "drop", "wrong_var", "non_integer", "estop", "extra", "fragment"]
WRITABLE = ("ACT", "GTO", "ATR", "ADR", "FOR", "SPE", "POS")
READABLE = (*WRITABLE, "STA", "PRE", "OBJ", "FLT")
BITS = ("ACT", "GTO", "ATR", "ADR")


class RobotiqServer:
    """The simulated gripper and its server on 127.0.0.1 (an ephemeral port, see :attr:`port`)."""

    def __init__(
        self,
        *,
        activation_s: float = 1.0,
        min_rate: float = 102.0,  # registers/s at SPE 0: Hand-E 20 mm/s over its 50 mm / 255 registers
        max_rate: float = 765.0,  # registers/s at SPE 255: 150 mm/s
        open_limit: int = 0,
        closed_limit: int = 255,
        object_at: int | None = None,
        inner_object_at: int | None = None,
        activation_fault: int | None = None,
        terminator: bytes = b"",
        reply_delay_s: float = 0.0,
    ) -> None:
        self.activation_s, self.min_rate, self.max_rate = activation_s, min_rate, max_rate
        self.open_limit, self.closed_limit = open_limit, closed_limit
        self.object_at, self.inner_object_at, self.activation_fault = (
            object_at,
            inner_object_at,
            activation_fault,
        )
        self.terminator, self.reply_delay_s = terminator, reply_delay_s
        self.fault_mode: FaultMode | None = None
        self.overlaps = 0
        self.connections = 0
        self.regs = dict.fromkeys(READABLE, 0)
        self._pos = 0.0
        self._requested = 0
        self._moving = False
        self._active_at: float | None = None
        self._t = time.monotonic()
        self._log: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._listener = socket.create_server(("127.0.0.1", 0))
        self._listener.settimeout(0.02)
        self.port: int = self._listener.getsockname()[1]
        self._threads: list[threading.Thread] = []

    # -- lifecycle -----------------------------------------------------------------------------------------

    def start(self) -> RobotiqServer:
        self._spawn(self._accept_loop)
        return self

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self._listener.close()

    def __enter__(self) -> RobotiqServer:
        return self.start()

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    @property
    def commands(self) -> list[str]:
        """Every request line received so far, in order."""
        with self._lock:
            return list(self._log)

    def set_position(self, register: int) -> None:
        """Put the fingers at ``register`` at rest, as if they had been moved there."""
        with self._lock:
            self._pos, self._moving = float(register), False
            self.regs["POS"] = register

    def _spawn(self, target: Callable[..., None], *args: object) -> None:
        thread = threading.Thread(target=target, args=args, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            self.connections += 1
            self._spawn(self._serve, conn)

    def _serve(self, conn: socket.socket) -> None:
        conn.settimeout(0.02)
        buffer = b""
        with conn:
            while not self._stop.is_set():
                if b"\n" not in buffer:
                    try:
                        chunk = conn.recv(4096)
                    except TimeoutError:
                        continue
                    except OSError:  # reset by the client: this connection is over
                        return
                    if not chunk:
                        return
                    buffer += chunk
                    continue
                raw, _, buffer = buffer.partition(b"\n")
                line = raw.decode("ascii", "replace").strip()
                if not line:
                    continue
                with self._lock:
                    self._log.append(line)
                    reply = self._handle(line)
                    mode = self.fault_mode
                if mode == "drop":
                    return
                if mode == "silent":
                    continue
                time.sleep(self.reply_delay_s)
                if buffer or select.select([conn], [], [], 0)[0]:
                    self.overlaps += 1
                try:
                    self._send(conn, reply, mode)
                except OSError:  # the client went away mid-reply: this connection is over
                    return

    def _send(self, conn: socket.socket, reply: str, mode: FaultMode | None) -> None:
        data = reply.encode("ascii") + self.terminator
        if mode == "fragment":
            for i in range(len(data)):
                conn.sendall(data[i : i + 1])
                time.sleep(0.001)
            return
        conn.sendall(data * 2 if mode == "extra" else data)

    # -- the simulated gripper (called with the lock held) -------------------------------------------------

    def _handle(self, line: str) -> str:
        self._advance(time.monotonic())
        words = line.split()
        if len(words) == 2 and words[0] == "GET" and words[1] in READABLE:
            return self._corrupt(words[1], self._read(words[1]))
        if len(words) >= 3 and len(words) % 2 == 1 and words[0] == "SET":
            pairs = list(zip(words[1::2], words[2::2], strict=True))
            if all(_valid(var, value) for var, value in pairs):
                self._write({var: int(value) for var, value in pairs})
                return "garbage\x07" if self.fault_mode in ("garbage", "wrong_var", "non_integer") else "ack"
        return "err"

    def _corrupt(self, var: str, value: int) -> str:
        match self.fault_mode:
            case "garbage":
                return "\x00\x7f??"
            case "wrong_var":
                return f"{'STA' if var != 'STA' else 'POS'} {value}"
            case "non_integer":
                return f"{var} 1.5e3"
            case "estop":
                return f"{var} ?"
        return f"{var} {value}"

    def _read(self, var: str) -> int:
        if var == "OBJ" and self.regs["GTO"] == 0:
            return 0
        return self.regs[var]

    def _write(self, values: dict[str, int]) -> None:
        was_active = self.regs["ACT"]
        new_request = "POS" in values or values.get("GTO") == 1
        self.regs.update({var: value for var, value in values.items() if var != "POS"})
        if "POS" in values:
            self._requested = values["POS"]
        if self.regs["ACT"] == 0:
            self.regs.update(STA=0, FLT=0, OBJ=0)
            self._moving, self._active_at = False, None
        elif not was_active:
            self.regs.update(STA=1, FLT=0)
            self._active_at = time.monotonic() + self.activation_s
        if self.regs["GTO"] == 0:
            self._moving = False  # GTO 0 stops the fingers where they are
        elif new_request:
            if self.regs["STA"] != 3:
                self.regs["FLT"] = 0x07 if self.regs["ACT"] == 0 else 0x05
                return
            self.regs["PRE"] = self._requested
            self.regs.update(OBJ=0, FLT=0)
            self._moving = True

    def _advance(self, now: float) -> None:
        dt, self._t = now - self._t, now
        if self._active_at is not None and now >= self._active_at:
            self._active_at = None
            if self.activation_fault is None:
                self.regs["STA"] = 3
            else:
                self.regs["FLT"] = self.activation_fault
        if not self._moving:
            return
        target = float(min(max(self.regs["PRE"], self.open_limit), self.closed_limit))
        rate = self.min_rate + (self.max_rate - self.min_rate) * self.regs["SPE"] / 255
        step = rate * dt
        pos, obj = self._pos, 3
        if target > pos:
            new = min(pos + step, target)
            if self.object_at is not None and pos <= self.object_at < target and new >= self.object_at:
                new, obj = float(self.object_at), 2
        else:
            new = max(pos - step, target)
            inner = self.inner_object_at
            if inner is not None and target < inner <= pos and new <= inner:
                new, obj = float(inner), 1
        self._pos = new
        if new == target or obj != 3:
            self._moving = False
            self.regs["OBJ"] = obj
        self.regs["POS"] = round(new)


def _valid(var: str, value: str) -> bool:
    return var in WRITABLE and value.isdigit() and int(value) <= (1 if var in BITS else 255)
