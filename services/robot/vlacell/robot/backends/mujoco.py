"""The ``mujoco`` backend: the MuJoCo twin (:class:`~vlacell.robot.twin.sim.TwinSim`) behind the backend
interface, plus twin-only extras (reset to a scenario, camera frames, object poses, task checks).

Threading: like every backend, driven from one thread (the control loop); the twin's OpenGL contexts belong
to that thread too, so call :meth:`MujocoBackend.render` from it.

Time: :meth:`MujocoBackend.wait_cycle` advances physics by one control period (8 ms by default) and returns as
soon as that is computed: simulated time runs as fast as the CPU allows, and ``BackendState.stamp_ns`` is
simulated time. Pacing to the wall clock is the control loop's job (it compares the stamps with its clock).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from vlacell.contracts.messages import ObjectPose
from vlacell.contracts.scenario import CubeColor, Scenario
from vlacell.robot.backends.base import (
    BackendConfig,
    BackendError,
    BackendState,
    RobotBackend,
    Vector,
    register_backend,
)
from vlacell.robot.kinematics import canonical_quat
from vlacell.robot.twin.model import CAMERAS, CameraName
from vlacell.robot.twin.sim import TwinConfig, TwinSim


class MujocoBackend(RobotBackend):
    """The twin as a robot backend. Not thread-safe (see the module docstring)."""

    def __init__(self, config: MujocoConfig) -> None:
        """Store the configuration; nothing is built until :meth:`connect`."""
        self.config = config
        self.control_period_s = config.control_period_s
        self._sim: TwinSim | None = None
        self._linear = np.zeros(3)
        self._angular = np.zeros(3)
        self._gripper: float | None = None

    @property
    def sim(self) -> TwinSim:
        """The running twin. Raises :class:`BackendError` when not connected."""
        if self._sim is None:
            raise BackendError("the mujoco backend is not connected: call connect() first")
        return self._sim

    def connect(self) -> None:
        """Build the model and reset it to ``config.scenario`` (idempotent). Raises :class:`BackendError`."""
        if self._sim is None:
            sim = TwinSim(self.config)
            sim.reset(self.config.scenario)
            self._sim = sim

    def close(self) -> None:
        """Release the twin and its OpenGL contexts (idempotent)."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None
        self._linear[:] = 0.0
        self._angular[:] = 0.0
        self._gripper = None

    def read_state(self) -> BackendState:
        """The twin's measured state. Raises :class:`BackendError` when not connected."""
        return self.sim.state()

    def command_twist(self, linear_mps: Vector, angular_radps: Vector) -> None:
        """Track this base-frame twist from the next :meth:`wait_cycle` on. Raises ``ValueError`` for anything
        but 3 + 3 finite floats, :class:`BackendError` when not connected."""
        self.sim  # noqa: B018  (raises when not connected)
        linear = np.asarray(linear_mps, dtype=np.float64)
        angular = np.asarray(angular_radps, dtype=np.float64)
        if linear.shape != (3,) or angular.shape != (3,) or not np.all(np.isfinite(np.r_[linear, angular])):
            raise ValueError(f"a twist is 3 + 3 finite floats, got {linear_mps!r}, {angular_radps!r}")
        self._linear[:] = linear
        self._angular[:] = angular

    def command_gripper(self, position_m: float) -> None:
        """Move the fingers towards ``position_m`` of opening per finger (0..0.025 m, clipped)."""
        self.sim  # noqa: B018
        if not math.isfinite(position_m):
            raise ValueError(f"gripper position must be finite, got {position_m}")
        self._gripper = float(position_m)

    def hold(self) -> None:
        """Zero the twist and brake the joints where they are now."""
        self._linear[:] = 0.0
        self._angular[:] = 0.0
        self.sim.hold()

    def wait_cycle(self) -> None:
        """Advance the twin by one control period with the stored commands (not paced: see the module doc)."""
        self.sim.step(self._linear, self._angular, self._gripper)

    # -- twin-only extras ----------------------------------------------------------------------------------

    def reset(self, scenario: Scenario | None = None) -> None:
        """Reset the twin to ``scenario`` (default: ``config.scenario``); stored commands are cleared."""
        self._linear[:] = 0.0
        self._angular[:] = 0.0
        self._gripper = None
        self.sim.reset(scenario if scenario is not None else self.config.scenario)

    def render(self, camera: CameraName) -> np.ndarray[Any, np.dtype[np.uint8]]:
        """An RGB frame (height, width, 3) uint8 of ``top``, ``side`` or ``wrist``."""
        return self.sim.render(camera)

    def object_poses(self) -> dict[str, tuple[Vector, Vector]]:
        """Poses of the scenario's cubes, box and distractors (see :meth:`TwinSim.object_poses`)."""
        return self.sim.object_poses()

    def task_status(self, cube_color: CubeColor) -> tuple[bool, bool]:
        """``(grasped, in_box)`` of that cube (see :meth:`TwinSim.task_status`)."""
        return self.sim.task_status(cube_color)

    # -- the robot service's SimulatedCell protocol (wire-level types) ---------------------------------------

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The twin's camera devices."""
        return CAMERAS

    def scene_objects(self) -> list[ObjectPose]:
        """Every scenario object as a wire ``ObjectPose`` (base frame, canonical quaternion)."""
        scenario = self.sim.scenario
        colors: dict[str, tuple[str, str, str]] = {
            f"cube_{c.color}": ("cube", c.color, "") for c in scenario.cubes
        }
        colors["box"] = ("box", scenario.box.color, scenario.box.shape)
        for i, distractor in enumerate(scenario.distractors):
            colors[f"distractor_{i}"] = ("distractor", distractor.color, distractor.kind)
        out = []
        for name, (position, quat) in self.object_poses().items():
            kind, color, shape = colors.get(name, ("object", "", ""))
            q = canonical_quat(quat)
            out.append(ObjectPose(name=name, kind=kind, color=color, shape=shape,
                                  position_m=(float(position[0]), float(position[1]), float(position[2])),
                                  orientation_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3]))))  # fmt: skip
        return out

    def task_signals(self) -> tuple[dict[str, bool], dict[str, bool]]:
        """(grasped, in box) per cube colour of the scenario."""
        status = {c.color: self.task_status(c.color) for c in self.sim.scenario.cubes}
        return {k: v[0] for k, v in status.items()}, {k: v[1] for k, v in status.items()}

    def reset_scenario(self, scenario: Scenario | None) -> Scenario:
        """Reset to ``scenario`` (``None`` = the configured one); returns the scene now shown. Control thread."""
        self.reset(scenario)
        return self.sim.scenario

    @property
    def scenario(self) -> Scenario:
        """The current scenario."""
        return self.sim.scenario

    @property
    def scenario_seed(self) -> int | None:
        """The seed the current scenario was drawn from (None if hand-made)."""
        return self.sim.scenario.seed


@register_backend("mujoco", MujocoBackend)
class MujocoConfig(BackendConfig, TwinConfig):
    """Configuration of the ``mujoco`` backend: every :class:`TwinConfig` field and the scenario that
    :meth:`MujocoBackend.connect` resets to."""

    type: Literal["mujoco"] = "mujoco"
    scenario: Scenario = Scenario.default()
