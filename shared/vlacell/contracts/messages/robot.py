"""Robot messages: measured state, commands for every control mode, chunk requests.

Frames: ``base`` is the robot base frame (x forward, z up, metres). Quaternions are (x, y, z, w) with the
sign made canonical (w >= 0) so a pose has exactly one representation.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Self

from pydantic import Field, model_validator

from vlacell.contracts.limits import (
    MAX_CHUNK_STEPS,
    MAX_COMMAND_SPEED_MPS,
    MAX_COMMAND_SPEED_RADPS,
    MAX_STAMP_NS,
)
from vlacell.contracts.messages.base import Message, register
from vlacell.contracts.reference import ActionMapping

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Joints = tuple[float, float, float, float, float, float]


def check_quaternion(q: Quat, name: str) -> None:
    """Raise ``ValueError`` unless ``q`` is a unit quaternion with w >= 0."""
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f"{name} must be a unit quaternion (norm {norm:.6f})")
    if q[3] < 0.0:
        raise ValueError(f"{name} must be canonical (w >= 0)")


class ControlMode(StrEnum):
    """What the robot is currently tracking."""

    IDLE = "idle"
    TWIST = "twist"
    POSE = "pose"
    JOINT = "joint"
    CHUNK = "chunk"
    HOLD = "hold"
    ESTOP = "estop"


class ControlAuthority(StrEnum):
    """Who may move the arm: exactly one at a time, switched explicitly (the robot's ``POST /authority``).

    - ``policy``: action chunks (inside episodes); twist, pose, joint and gripper commands are refused.
    - ``teleop``: twist, pose, joint and gripper commands (an operator, a tool); chunks are refused and the
      policy is not asked for any.

    The e-stop is nobody's: anyone may latch it under either authority."""

    POLICY = "policy"
    TELEOP = "teleop"


@register
class RobotState(Message):
    """Measured robot state and the command actually applied, at one control tick.

    ``header.stamp_ns`` is the measurement time. ``applied_*`` is what the safety layer let through to the
    motors this tick (never the raw request); ``safety_reasons`` says why it differs from the request (clamps,
    stops), empty when the request went through unchanged. ``applied_observation_stamp_ns``: in chunk mode, the
    stamp of the observation the applied action step was computed from (None otherwise), which ties every
    motor command to the camera frames behind it; ``applied_chunk_received_ns``: when the robot service received
    that step's chunk (ns, the cell's clock, to a control tick's resolution where the cell's time moves in
    ticks), the chain's last stamp but one. ``authority``: who may command the arm now.

    Version 3 added ``applied_chunk_received_ns``; v2 payloads (recordings made before) read as v3 without it.
    """

    SCHEMA = "vlacell.robot.RobotState"
    VERSION = 3
    READS_VERSIONS = frozenset({2})

    joint_positions_rad: Joints
    joint_velocities_radps: Joints
    tcp_position_m: Vec3
    tcp_orientation_xyzw: Quat
    tcp_linear_mps: Vec3
    tcp_angular_radps: Vec3
    gripper_position_m: float = Field(ge=0.0)
    mode: ControlMode
    applied_linear_mps: Vec3
    applied_angular_radps: Vec3
    applied_gripper_position_m: float | None = Field(default=None, ge=0.0)
    estop_latched: bool = False
    protective_stop: bool = False
    safety_reasons: tuple[str, ...] = ()
    applied_observation_stamp_ns: int | None = Field(default=None, ge=0, le=MAX_STAMP_NS)
    applied_chunk_received_ns: int | None = Field(default=None, ge=0, le=MAX_STAMP_NS)
    authority: ControlAuthority = ControlAuthority.POLICY

    @model_validator(mode="after")
    def _check_quaternion(self) -> Self:
        check_quaternion(self.tcp_orientation_xyzw, "tcp_orientation_xyzw")
        return self


@register
class TwistCommand(Message):
    """A Cartesian velocity request in the base frame (teleop, tools).

    ``gripper_position_m`` is the requested opening per finger (None = leave the gripper as it is). The robot
    holds the twist until ``timeout_ms`` after it arrived, or the safety watchdog's bound if shorter.
    """

    SCHEMA = "vlacell.robot.TwistCommand"
    VERSION = 1

    linear_mps: Vec3
    angular_radps: Vec3
    gripper_position_m: float | None = Field(default=None, ge=0.0)
    timeout_ms: int = Field(default=100, gt=0, le=10_000)


@register
class PoseCommand(Message):
    """Move the TCP to a pose in the base frame, at most at the given speeds (the safety limits still apply)."""

    SCHEMA = "vlacell.robot.PoseCommand"
    VERSION = 1

    position_m: Vec3
    orientation_xyzw: Quat
    max_linear_speed_mps: float = Field(default=0.1, gt=0.0, le=MAX_COMMAND_SPEED_MPS)
    max_angular_speed_radps: float = Field(default=0.5, gt=0.0, le=MAX_COMMAND_SPEED_RADPS)

    @model_validator(mode="after")
    def _check_quaternion(self) -> Self:
        check_quaternion(self.orientation_xyzw, "orientation_xyzw")
        return self


@register
class JointCommand(Message):
    """Move the joints to positions (radians), at most at ``max_joint_speed_radps`` per joint."""

    SCHEMA = "vlacell.robot.JointCommand"
    VERSION = 1

    positions_rad: Joints
    max_joint_speed_radps: float = Field(default=0.5, gt=0.0, le=MAX_COMMAND_SPEED_RADPS)


@register
class GripperCommand(Message):
    """Move the fingers to ``position_m`` of opening per finger (0 = closed)."""

    SCHEMA = "vlacell.robot.GripperCommand"
    VERSION = 1

    position_m: float = Field(ge=0.0)


@register
class ChunkRequest(Message):
    """The robot's action executor asks for a new chunk: its queue fell below the threshold fraction.

    ``remaining_steps`` are still queued, ``remaining_s`` of motion; ``last_chunk_stamp_ns`` identifies the chunk
    being executed (its observation stamp), 0 if none. ``observe_at_stamp`` (v2; exact lockstep): the twin holds
    its time at ``header.stamp_ns`` until the answer comes, and renders its cameras at that instant; answer from
    the frame set captured then and the robot state of that instant, not from whatever arrived last (a chunk
    from an older observation is refused).
    """

    SCHEMA = "vlacell.robot.ChunkRequest"
    VERSION = 2
    READS_VERSIONS = frozenset({1})

    remaining_steps: int = Field(ge=0, le=MAX_CHUNK_STEPS * 2)
    remaining_s: float = Field(ge=0.0, le=3600.0)
    last_chunk_stamp_ns: int = Field(ge=0, le=MAX_STAMP_NS)
    observe_at_stamp: bool = False


@register
class RobotInfo(Message):
    """What the robot is and how it reads normalised actions: published about once a second and at every episode
    start, so a policy that joins late and every recording know it.

    ``backend``: the registry name (``mujoco``, ``ur_rtde``); ``action_mapping``: the m/s and rad/s per unit of
    normalised action, the gripper threshold and openings, and the frame the robot reads twist actions in;
    ``control_period_s``: seconds between control ticks. ``lockstep_exact`` (v2): the twin holds its time at
    every chunk request until the answer (a policy then answers requests only: see ``ChunkRequest``).
    """

    SCHEMA = "vlacell.robot.RobotInfo"
    VERSION = 2
    READS_VERSIONS = frozenset({1})

    backend: str = Field(min_length=1, max_length=64)
    action_mapping: ActionMapping
    action_names: tuple[str, ...] = Field(min_length=1, max_length=64)
    control_period_s: float = Field(gt=0.0, le=10.0)
    lockstep_exact: bool = False


@register
class EstopCommand(Message):
    """Latch the e-stop (anyone may stop the arm; only the robot's ``POST /estop/reset`` clears it).

    The robot handles it on the bus's delivery thread, ahead of every queued command."""

    SCHEMA = "vlacell.robot.EstopCommand"
    VERSION = 1

    reason: str = Field(min_length=1, max_length=200)
