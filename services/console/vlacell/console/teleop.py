"""Teleoperation: a gamepad or keyboard frame becomes a base-frame TCP twist, and a deadman stops the arm.

The operator's input arrives as :class:`PadFrame` (what the page reads from the browser's Gamepad API, or its
keyboard fallback fills in the same fields). The mapping is the reference cell's 6-DoF one, in the robot's base
frame (x away from the base, y to its left, z up), with a dead zone of :data:`DEAD_ZONE` on every axis:

====================  ==========================  =====================================
input                 Gamepad API (standard)      twist
====================  ==========================  =====================================
left stick up/down    ``axes[1]`` (up = -1)       +x / -x
left stick left/right ``axes[0]`` (left = -1)     +y / -y
right trigger / left  ``buttons[7]`` / ``[6]``    +z / -z
right stick x         ``axes[2]``                 roll (about x), right = +
right stick y         ``axes[3]`` (up = -1)       pitch (about y), up = +
left / right bumper   ``buttons[4]`` / ``[5]``    yaw (about z) + / -
A (``buttons[0]``)    press                       close / open the gripper (a toggle)
====================  ==========================  =====================================

Full deflection is one unit of the normalised action the robot announces (``robot.info``: its m/s and rad/s
per unit), times the operator's speed fraction, so a teleoperated episode's actions span the same [-1, 1] as
a policy's and export exactly like one.

:class:`Deadman` is the console's side of "nothing moves unless a hand is on the controls": a frame older
than its timeout, letting go of every control, a lost focus or a closed socket all give a *stop*: a zero twist
that expires on arrival (:data:`STOP_TIMEOUT_MS`), so the robot's own deadman takes over at once and brakes at its
stop deceleration instead of its (gentler) acceleration limit. The robot adds its own bound (each twist expires
after ``timeout_ms``; its watchdog ramps the arm to zero), so a console that dies mid-motion stops the arm too.
Pure and single-threaded; times are monotonic nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

#: every axis reads 0 within this much of rest, and rises from 0 to 1 over the rest of its travel
DEAD_ZONE = 0.1

Vec3 = tuple[float, float, float]


class PadFrame(BaseModel):
    """One reading of the operator's controls, sent by the page at a fixed rate (sticks in -1..1, triggers in
    0..1, bumpers pressed or not, ``gripper`` the state the operator wants: open, closed, or None = unchanged)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    type: Literal["pad"] = "pad"
    seq: int = Field(ge=0)
    lx: float = Field(default=0.0, ge=-1.0, le=1.0)
    ly: float = Field(default=0.0, ge=-1.0, le=1.0)
    rx: float = Field(default=0.0, ge=-1.0, le=1.0)
    ry: float = Field(default=0.0, ge=-1.0, le=1.0)
    lt: float = Field(default=0.0, ge=0.0, le=1.0)
    rt: float = Field(default=0.0, ge=0.0, le=1.0)
    lb: bool = False
    rb: bool = False
    gripper: Literal["open", "closed"] | None = None
    source: Literal["gamepad", "keyboard", "terminal"] = "gamepad"


def dead_zone(value: float, zone: float = DEAD_ZONE) -> float:
    """``value`` with the dead zone taken out: 0 within ``zone`` of rest, then linear up to +-1 at full travel."""
    magnitude = abs(value)
    if magnitude <= zone:
        return 0.0
    return float(np.copysign(min(1.0, (magnitude - zone) / (1.0 - zone)), value))


def pad_action(frame: PadFrame, zone: float = DEAD_ZONE) -> tuple[Vec3, Vec3]:
    """The normalised (linear, angular) action of a frame, each component in -1..1 (see the module table)."""
    linear = (
        -dead_zone(frame.ly, zone),
        -dead_zone(frame.lx, zone),
        dead_zone(frame.rt, zone) - dead_zone(frame.lt, zone),
    )
    angular = (dead_zone(frame.rx, zone), -dead_zone(frame.ry, zone), float(frame.lb) - float(frame.rb))
    return linear, angular


def is_released(frame: PadFrame, zone: float = DEAD_ZONE) -> bool:
    """Whether no control is deflected past the dead zone (the gripper state does not count)."""
    linear, angular = pad_action(frame, zone)
    return not any(linear) and not any(angular)


@dataclass(frozen=True)
class Scales:
    """What one unit of action means on this robot (``robot.info``), and the operator's speed fraction."""

    linear_mps: float
    angular_radps: float
    gripper_open_m: float
    gripper_closed_m: float
    speed_fraction: float = 1.0


#: a stop's twist expires after this long on the robot (ms): its deadman stop follows on the next tick
STOP_TIMEOUT_MS = 1


@dataclass(frozen=True)
class TeleopTwist:
    """A twist to publish: base frame, m/s and rad/s; the gripper opening per finger (None = unchanged);
    ``stop``: a deadman stop (publish it expiring at once, :data:`STOP_TIMEOUT_MS`)."""

    linear_mps: Vec3
    angular_radps: Vec3
    gripper_position_m: float | None
    stop: bool = False

    @property
    def moving(self) -> bool:
        return any(self.linear_mps) or any(self.angular_radps)


ZERO: Vec3 = (0.0, 0.0, 0.0)
STOP = TeleopTwist(ZERO, ZERO, None, stop=True)


def frame_twist(frame: PadFrame, scales: Scales, zone: float = DEAD_ZONE) -> TeleopTwist:
    """The twist a frame asks for on a robot with these scales."""
    (vx, vy, vz), (wx, wy, wz) = pad_action(frame, zone)
    k_lin, k_ang = scales.linear_mps * scales.speed_fraction, scales.angular_radps * scales.speed_fraction
    grip = {None: None, "open": scales.gripper_open_m, "closed": scales.gripper_closed_m}[frame.gripper]
    return TeleopTwist((vx * k_lin, vy * k_lin, vz * k_lin), (wx * k_ang, wy * k_ang, wz * k_ang), grip)


class Deadman:
    """Per operator link: the last frame's time, and whether the arm was last told to move.

    :meth:`frame` takes a frame and returns the twist to publish (a stop when it lets go of a moving arm);
    :meth:`check` (call it at least at the frame rate) returns :data:`STOP` once when the last frame is older than
    ``timeout_ns`` while moving, else None; :meth:`release` (focus lost, socket closed) returns :data:`STOP`.
    Not thread-safe (one event loop)."""

    def __init__(self, timeout_ns: int) -> None:
        if timeout_ns <= 0:
            raise ValueError(f"the deadman timeout must be positive, got {timeout_ns} ns")
        self.timeout_ns = timeout_ns
        self.last_frame_ns: int | None = None
        self.moving = False
        self.last_seq = -1
        self.last_gripper_m: float | None = None  # the opening last sent (None: none yet)
        self.stops = 0  # zero twists sent because the operator let go, lost focus, or the link went quiet

    def frame(self, frame: PadFrame, now_ns: int, scales: Scales) -> TeleopTwist | None:
        """The twist to publish for ``frame`` at ``now_ns``, or None when there is nothing to send: a frame older
        than one already applied (out of order), or the controls still at rest with the gripper as it was. Held
        still, nothing is sent: a plain zero twist would replace the robot's deadman stop (its stop deceleration)
        by an ordinary one (its gentler acceleration limit)."""
        if frame.seq <= self.last_seq:
            return None
        self.last_seq = frame.seq
        self.last_frame_ns = now_ns
        twist = frame_twist(frame, scales)
        let_go = self.moving and not twist.moving
        self.moving = twist.moving
        gripper_changed = (
            twist.gripper_position_m is not None and twist.gripper_position_m != self.last_gripper_m
        )
        if twist.gripper_position_m is not None:
            self.last_gripper_m = twist.gripper_position_m
        if let_go:
            self.stops += 1
            return TeleopTwist(ZERO, ZERO, twist.gripper_position_m, stop=True)
        if not twist.moving and not gripper_changed:
            return None
        return twist

    def check(self, now_ns: int) -> TeleopTwist | None:
        """:data:`STOP` if the link went quiet while moving (once), else None."""
        if self.moving and self.last_frame_ns is not None and now_ns - self.last_frame_ns > self.timeout_ns:
            self.moving = False
            self.stops += 1
            return STOP
        return None

    def release(self) -> TeleopTwist:
        """Stop now (the page lost focus, the operator let go of everything, the socket closed)."""
        if self.moving:
            self.stops += 1
        self.moving = False
        return STOP
