"""A fake UR controller implementing the part of the ``ur_rtde`` interface the backend uses.

Test code only (a hardware boundary): ``FakeController`` holds joint state and integrates ``speedL`` twists with
damped-least-squares IK on the UR10e kinematics each ``waitPeriod`` (advancing a ManualClock by one period
instead of sleeping). It enforces the RTDE watchdog (no kick within 1 / min_hz of fake time -> the arm stops
and ``watchdog_tripped`` is set) and can be put into a protective stop, which only ``clear_protective_stop``
(the pendant) clears.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vlacell.core.clock import ManualClock
from vlacell.robot import kinematics

START_Q = np.array([0.0, -1.2, 1.6, -1.97, -1.5708, 0.0])


class FakeController:
    def __init__(
        self, clock: ManualClock, frequency_hz: float = 500.0, tcp_offset_m: Any = (0, 0, 0.15)
    ) -> None:
        self.clock = clock
        self.period_ns = int(1e9 / frequency_hz)
        self.tcp = np.array(tcp_offset_m, dtype=np.float64)
        self.q = START_Q.copy()
        self.qd = np.zeros(6)
        self.twist = np.zeros(6)
        self.watchdog_hz: float | None = None
        self.last_kick_ns = clock.monotonic_ns()
        self.watchdog_tripped = False
        self.protective = False
        self.connected = True
        self.calls: list[str] = []
        self.speedl_args: list[tuple[list[float], float, float]] = []

    def advance(self) -> None:
        self.clock.advance(self.period_ns)
        now = self.clock.monotonic_ns()
        if self.watchdog_hz and now - self.last_kick_ns > 1e9 / self.watchdog_hz:
            self.watchdog_tripped = True
            self.twist = np.zeros(6)
        if self.protective:
            self.twist = np.zeros(6)
        jac = kinematics.jacobian(self.q, self.tcp)
        damping = 1e-4
        self.qd = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), self.twist)
        self.q = self.q + self.qd * self.period_ns / 1e9


class FakeControl:
    """Stands in for ``rtde_control.RTDEControlInterface(host, frequency)``."""

    def __init__(self, controller: FakeController) -> None:
        self.c = controller

    def setWatchdog(self, min_frequency: float) -> bool:  # the ur_rtde API: camelCase
        self.c.watchdog_hz = min_frequency
        self.c.last_kick_ns = self.c.clock.monotonic_ns()
        return True

    def kickWatchdog(self) -> bool:
        self.c.last_kick_ns = self.c.clock.monotonic_ns()
        return True

    def initPeriod(self) -> int:
        return self.c.clock.monotonic_ns()

    def waitPeriod(self, t_start: int) -> None:
        self.c.advance()

    def speedL(self, xd: list[float], acceleration: float = 0.25, time: float = 0.0) -> bool:
        self.c.calls.append("speedL")
        self.c.speedl_args.append((list(xd), acceleration, time))
        if self.c.protective:
            return False
        self.c.twist = np.asarray(xd, dtype=np.float64).reshape(6)
        return True

    def speedStop(self, a: float = 10.0) -> bool:
        self.c.calls.append("speedStop")
        self.c.twist = np.zeros(6)
        return True

    def stopScript(self) -> None:
        self.c.calls.append("stopScript")

    def disconnect(self) -> None:
        self.c.connected = False


class FakeReceive:
    """Stands in for ``rtde_receive.RTDEReceiveInterface(host, frequency)``."""

    def __init__(self, controller: FakeController) -> None:
        self.c = controller

    def isConnected(self) -> bool:
        return self.c.connected

    def getActualQ(self) -> list[float]:
        return [float(v) for v in self.c.q]

    def getActualQd(self) -> list[float]:
        return self.c.qd.tolist()

    def getActualTCPPose(self) -> list[float]:
        t = kinematics.forward(self.c.q, self.c.tcp)
        quat = kinematics.matrix_to_quat_xyzw(t[:3, :3])
        angle = 2 * np.arctan2(np.linalg.norm(quat[:3]), quat[3])
        axis = quat[:3] / (np.linalg.norm(quat[:3]) or 1.0)
        return [*t[:3, 3].tolist(), *(axis * angle).tolist()]

    def getActualTCPSpeed(self) -> list[float]:
        return [float(v) for v in kinematics.jacobian(self.c.q, self.c.tcp) @ self.c.qd]

    def isProtectiveStopped(self) -> bool:
        return self.c.protective

    def isEmergencyStopped(self) -> bool:
        return False

    def disconnect(self) -> None:
        self.c.connected = False
