"""Robot messages: measured state and Cartesian commands.

Frames: ``base`` is the robot base frame (x forward, z up, metres). Quaternions are (x, y, z, w) with the
sign made canonical (w >= 0) so a pose has exactly one representation.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Self

from pydantic import Field, model_validator

from shared.messages.base import Message, register

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class ControlMode(StrEnum):
    """What the robot is currently tracking."""

    IDLE = "idle"
    TWIST = "twist"
    POSE = "pose"
    JOINT = "joint"
    HOLD = "hold"
    ESTOP = "estop"


@register
class RobotState(Message):
    """Measured robot state at one control tick (``header.stamp_ns`` = measurement time).

    ``safety_reasons`` lists why the last applied command differs from the requested one (clamps, stops);
    empty when the request was applied unchanged.
    """

    SCHEMA = "vlacell.robot.RobotState"
    VERSION = 1

    joint_positions_rad: tuple[float, ...] = Field(min_length=6, max_length=6)
    joint_velocities_radps: tuple[float, ...] = Field(min_length=6, max_length=6)
    tcp_position_m: Vec3
    tcp_orientation_xyzw: Quat
    gripper_position_m: float = Field(ge=0.0)
    mode: ControlMode
    estop_latched: bool = False
    safety_reasons: tuple[str, ...] = ()

    @model_validator(mode="after")
    def _check_quaternion(self) -> Self:
        norm = math.sqrt(sum(c * c for c in self.tcp_orientation_xyzw))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"tcp_orientation_xyzw must be a unit quaternion (norm {norm:.6f})")
        if self.tcp_orientation_xyzw[3] < 0.0:
            raise ValueError("tcp_orientation_xyzw must be canonical (w >= 0)")
        return self


@register
class TwistCommand(Message):
    """A Cartesian velocity request in ``header.frame_id`` (``base`` unless stated).

    ``gripper_position_m`` is the requested finger opening (None = leave the gripper as it is).
    The robot holds the twist until ``timeout_ms`` after ``header.stamp_ns``, then ramps to zero.
    """

    SCHEMA = "vlacell.robot.TwistCommand"
    VERSION = 1

    linear_mps: Vec3
    angular_radps: Vec3
    gripper_position_m: float | None = Field(default=None, ge=0.0)
    timeout_ms: int = Field(default=100, gt=0, le=10_000)
