"""The robot backend interface, its configuration base and the backend registry.

A backend is the boundary to motion hardware: the MuJoCo twin or a real UR controller. It reads measured
state and applies *already safety-checked* commands; it never decides limits itself. Every backend is driven
from one thread (the robot service's control loop): none of these methods is thread-safe unless stated.

Registry (:class:`vlacell.core.registry.Registry`): each backend has a config class registered under a name with
:func:`register_backend` (``mujoco``, ``ur_rtde``); :func:`make_backend` builds a backend from its config and
raises :class:`UnknownBackendError` for a name nobody registered.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from vlacell.core.registry import Registry, UnknownNameError

Vector = np.ndarray[Any, np.dtype[np.float64]]


class BackendError(RuntimeError):
    """The backend cannot do what was asked (connection lost, controller refused, model invalid)."""


@dataclass(frozen=True)
class BackendState:
    """Measured state at one control tick. Positions in metres / radians, base frame, float64 arrays.

    - ``tcp_orientation_xyzw``: unit quaternion (x, y, z, w), canonical sign (w >= 0).
    - ``jacobian``: (6, 6) TCP Jacobian, rows = linear xyz then angular xyz (base frame), columns = joints.
    - ``protective_stop``: the controller itself has stopped (a real UR's protective stop; never set by the twin
      unless it detects an unrecoverable simulation state).
    """

    stamp_ns: int
    joint_positions_rad: Vector
    joint_velocities_radps: Vector
    tcp_position_m: Vector
    tcp_orientation_xyzw: Vector
    tcp_linear_mps: Vector
    tcp_angular_radps: Vector
    gripper_position_m: float
    jacobian: Vector
    protective_stop: bool = False


class RobotBackend(ABC):
    """Motion hardware behind the safety layer. See the module docstring for threading."""

    #: the backend's native control period in seconds (the twin's control step; 0.002 s for UR e-series RTDE)
    control_period_s: float

    @abstractmethod
    def connect(self) -> None:
        """Open the connection / build the model. Raises :class:`BackendError`."""

    @abstractmethod
    def close(self) -> None:
        """Stop motion and release the connection (idempotent; never raises for an already closed backend)."""

    @abstractmethod
    def read_state(self) -> BackendState:
        """The latest measured state. Raises :class:`BackendError` if the connection is lost."""

    @abstractmethod
    def command_twist(self, linear_mps: Vector, angular_radps: Vector) -> None:
        """Track this TCP twist (base frame) until the next command. Raises :class:`BackendError`."""

    @abstractmethod
    def command_gripper(self, position_m: float) -> None:
        """Move the fingers to ``position_m`` of opening per finger. Raises :class:`BackendError`."""

    @abstractmethod
    def hold(self) -> None:
        """Stop the arm now (zero twist with the backend's own fastest safe deceleration)."""

    @abstractmethod
    def wait_cycle(self) -> None:
        """Block until the next control cycle: the twin advances its physics by one control period; a real
        controller waits for its next RTDE period. The control loop calls it once per tick."""


class BackendConfig(BaseModel):
    """Base of backend configurations. Subclasses set ``type`` (a Literal of their registry name)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    type: str


class UnknownBackendError(UnknownNameError):
    """No backend is registered under the requested name."""


#: built-in backends, imported on first use so that a real cell never imports MuJoCo (and vice versa)
BACKENDS: Registry[BackendConfig, Callable[[Any], RobotBackend]] = Registry(
    "robot backend",
    {"mujoco": "vlacell.robot.backends.mujoco", "ur_rtde": "vlacell.robot.backends.ur_rtde"},
    UnknownBackendError,
)


def register_backend[C: type[BackendConfig]](
    name: str, factory: Callable[[Any], RobotBackend]
) -> Callable[[C], C]:
    """Class decorator for a backend config: ``@register_backend("mujoco", MujocoBackend)``."""
    return BACKENDS.register(name, factory)


def parse_backend_config(value: Any) -> BackendConfig:
    """Build the config of the backend named by ``value["type"]`` (settings: environment or command line).

    Raises :class:`UnknownBackendError` or pydantic's ``ValidationError``.
    """
    return BACKENDS.parse(value)


def make_backend(config: BackendConfig) -> RobotBackend:
    """Build the backend that ``config`` describes. Raises :class:`UnknownBackendError`."""
    return BACKENDS.factory(config)(config)
