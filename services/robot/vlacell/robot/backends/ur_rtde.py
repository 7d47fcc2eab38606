"""Real UR e-series backend over RTDE (the ``ur_rtde`` library) with a Robotiq gripper on its URCap socket.

Each control cycle: ``initPeriod`` -> ``speedL(twist, acceleration, period)`` -> ``kickWatchdog`` ... then
``waitPeriod``. The RTDE watchdog (``setWatchdog``) makes the controller stop the arm by itself if this process
stops kicking it (a crashed or hung service never leaves the arm moving). A protective stop is read back each
tick and reported; it is never reset automatically (UR forbids it: a person must clear it on the pendant).

The gripper is driven from a worker thread (latest target wins), so a slow socket never stalls the 500 Hz
loop; its position is polled at ``gripper_poll_hz``. ``control_factory`` / ``receive_factory`` / ``gripper``
can be injected: the tests use a fake that implements the ``ur_rtde`` interface; the default imports it.
``clock`` stamps the state (wall time by default).
"""

from __future__ import annotations

import logging
import sys
import threading
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import Field

from vlacell.core.clock import SYSTEM_CLOCK, Clock
from vlacell.robot import kinematics
from vlacell.robot.backends.base import (
    BackendConfig,
    BackendError,
    BackendState,
    RobotBackend,
    Vector,
    register_backend,
)
from vlacell.robot.backends.robotiq import GripperError, RobotiqGripper

log = logging.getLogger(__name__)

RtdeFactory = Callable[[str, float], Any]


def _rtde_factories(
    control: RtdeFactory | None, receive: RtdeFactory | None
) -> tuple[RtdeFactory, RtdeFactory]:
    """The RTDE interfaces from the ``ur_rtde`` library, where not injected. Raises :class:`BackendError` when
    the library is missing (no wheel for this Python, e.g. 3.13: use Python 3.12)."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise BackendError(
            f"the ur_rtde library is not installed for Python {sys.version_info.major}.{sys.version_info.minor} "
            f"({exc}); it has wheels up to Python 3.12: run the real robot on Python 3.12 (the default image)"
        ) from exc
    return control or rtde_control.RTDEControlInterface, receive or rtde_receive.RTDEReceiveInterface


class UrRtdeBackend(RobotBackend):
    """See the module docstring. Control-thread use only, except the internal gripper worker."""

    def __init__(
        self,
        config: UrRtdeConfig,
        *,
        control_factory: RtdeFactory | None = None,
        receive_factory: RtdeFactory | None = None,
        gripper: RobotiqGripper | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self.config = config
        self._clock = clock
        self.control_period_s = 1.0 / config.frequency_hz
        self._control_factory = control_factory
        self._receive_factory = receive_factory
        self._gripper = gripper if gripper is not None else RobotiqGripper(stroke_m=config.gripper_stroke_m)
        self._c: Any = None
        self._r: Any = None
        self._t0: Any = None
        self._tcp_offset = np.array(config.tcp_offset_m, dtype=np.float64)
        self._gripper_lock = threading.Condition()
        self._gripper_target: float | None = None
        self._gripper_position_m = 0.0
        self._gripper_error: str | None = None
        self._gripper_thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._protective = False

    def connect(self) -> None:
        try:
            if self._control_factory is None or self._receive_factory is None:
                self._control_factory, self._receive_factory = _rtde_factories(
                    self._control_factory, self._receive_factory
                )
            self._c = self._control_factory(self.config.host, self.config.frequency_hz)
            self._r = self._receive_factory(self.config.host, self.config.frequency_hz)
            self._c.setWatchdog(self.config.watchdog_min_hz)
        except (RuntimeError, OSError) as exc:
            raise BackendError(f"cannot connect to the UR controller at {self.config.host}: {exc}") from exc
        if self.config.gripper_enabled:
            try:
                self._gripper.connect(self.config.gripper_host or self.config.host, self.config.gripper_port)
                self._gripper.activate()
                self._gripper_position_m = self._gripper.position_m()
            except GripperError as exc:
                raise BackendError(f"gripper: {exc}") from exc
            self._gripper_thread = threading.Thread(target=self._gripper_worker, name="gripper", daemon=True)
            self._gripper_thread.start()

    def close(self) -> None:
        self._closing.set()
        with self._gripper_lock:
            self._gripper_lock.notify_all()
        if self._c is not None:
            try:
                self._c.speedStop(self.config.stop_acceleration_mps2)
                self._c.stopScript()
                self._c.disconnect()
            except RuntimeError:
                log.exception("error while stopping the UR controller connection")
            self._c = None
        if self._r is not None:
            self._r.disconnect()
            self._r = None
        if self._gripper_thread is not None:
            self._gripper_thread.join(2.0)
            self._gripper.close()
            self._gripper_thread = None

    def _require(self) -> tuple[Any, Any]:
        if self._c is None or self._r is None:
            raise BackendError("UR backend is not connected")
        return self._c, self._r

    def read_state(self) -> BackendState:
        receive = self._require()[1]
        try:
            if not receive.isConnected():
                raise BackendError("RTDE receive connection lost")
            q = np.array(receive.getActualQ(), dtype=np.float64)
            qd = np.array(receive.getActualQd(), dtype=np.float64)
            pose = np.array(receive.getActualTCPPose(), dtype=np.float64)
            speed = np.array(receive.getActualTCPSpeed(), dtype=np.float64)
            protective = bool(receive.isProtectiveStopped()) or bool(receive.isEmergencyStopped())
        except RuntimeError as exc:
            raise BackendError(f"RTDE read failed: {exc}") from exc
        self._protective = protective
        with self._gripper_lock:
            gripper = self._gripper_position_m
        return BackendState(
            stamp_ns=self._clock.now_ns(),
            joint_positions_rad=q,
            joint_velocities_radps=qd,
            tcp_position_m=pose[:3],
            tcp_orientation_xyzw=kinematics.rotvec_to_quat_xyzw(pose[3:]),
            tcp_linear_mps=speed[:3],
            tcp_angular_radps=speed[3:],
            gripper_position_m=gripper,
            jacobian=kinematics.jacobian(q, self._tcp_offset),
            protective_stop=protective,
        )

    def command_twist(self, linear_mps: Vector, angular_radps: Vector) -> None:
        control = self._require()[0]
        if self._protective:
            return  # the controller has stopped the arm itself and refuses motion until cleared on the pendant
        xd = [float(v) for v in (*linear_mps, *angular_radps)]
        try:
            self._t0 = control.initPeriod()
            if not control.speedL(xd, self.config.speedl_acceleration_mps2, self.control_period_s):
                raise BackendError("controller refused speedL (is the robot in remote control?)")
            control.kickWatchdog()
        except RuntimeError as exc:
            raise BackendError(f"speedL failed: {exc}") from exc

    def command_gripper(self, position_m: float) -> None:
        if not self.config.gripper_enabled:
            return
        with self._gripper_lock:
            if self._gripper_error:
                raise BackendError(f"gripper failed: {self._gripper_error}")
            self._gripper_target = position_m
            self._gripper_lock.notify_all()

    def hold(self) -> None:
        if self._c is not None:
            try:
                self._c.speedStop(self.config.stop_acceleration_mps2)
            except RuntimeError as exc:
                raise BackendError(f"speedStop failed: {exc}") from exc

    def wait_cycle(self) -> None:
        control = self._require()[0]
        if self._t0 is None:
            self._t0 = control.initPeriod()
        control.waitPeriod(self._t0)
        self._t0 = None

    def _gripper_worker(self) -> None:
        poll_s = 1.0 / self.config.gripper_poll_hz
        while not self._closing.is_set():
            with self._gripper_lock:
                self._gripper_lock.wait_for(
                    lambda: self._gripper_target is not None or self._closing.is_set(), poll_s
                )
                target, self._gripper_target = self._gripper_target, None
            try:
                if target is not None:
                    self._gripper.move(target)
                position = self._gripper.position_m()
            except GripperError as exc:
                log.exception("gripper command failed")
                with self._gripper_lock:
                    self._gripper_error = str(exc)
                return
            with self._gripper_lock:
                self._gripper_position_m = position


@register_backend("ur_rtde", UrRtdeBackend)
class UrRtdeConfig(BackendConfig):
    """A real UR e-series controller (RTDE) and its Robotiq gripper."""

    type: Literal["ur_rtde"] = "ur_rtde"
    host: str = Field(min_length=1, description="controller IP or host name")
    frequency_hz: float = Field(default=500.0, gt=0.0, le=500.0, description="RTDE rate (e-series: 500)")
    watchdog_min_hz: float = Field(
        default=10.0, gt=0.0, description="controller stops if not kicked this often"
    )
    speedl_acceleration_mps2: float = Field(default=0.5, gt=0.0)
    stop_acceleration_mps2: float = Field(default=2.0, gt=0.0)
    tcp_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.15)
    gripper_enabled: bool = True
    gripper_host: str | None = None
    gripper_port: int = 63352
    gripper_stroke_m: float = 0.025
    gripper_poll_hz: float = Field(default=20.0, gt=0.0)
