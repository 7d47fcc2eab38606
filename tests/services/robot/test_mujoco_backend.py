"""The ``mujoco`` backend through the :class:`RobotBackend` interface only, plus its registry entry and extras."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (it picks its GL platform then)

import numpy as np
import pytest

from vlacell.contracts.scenario import Scenario
from vlacell.robot.backends.base import (
    BACKENDS,
    BackendError,
    RobotBackend,
    make_backend,
    parse_backend_config,
)
from vlacell.robot.backends.mujoco import MujocoBackend, MujocoConfig


def test_the_interface_moves_the_twin() -> None:
    backend: RobotBackend = make_backend(MujocoConfig(stamp_epoch_ns=5_000))
    try:
        backend.connect()
        backend.connect()  # idempotent
        assert backend.control_period_s == pytest.approx(0.008)
        start = backend.read_state()
        assert start.stamp_ns == 5_000
        backend.command_twist(np.array([0.0, 0.05, 0.0]), np.zeros(3))
        backend.command_gripper(0.0)
        for _ in range(100):
            backend.wait_cycle()
        moved = backend.read_state()
        assert moved.stamp_ns == 5_000 + 100 * 8_000_000
        displacement = moved.tcp_position_m - start.tcp_position_m
        assert 0.038 < displacement[1] < 0.0415  # 0.8 s at 0.05 m/s (velocity feed-forward: no servo lag)
        assert abs(displacement[0]) < 0.002 and abs(displacement[2]) < 0.002
        assert moved.gripper_position_m < 0.001
        backend.hold()
        for _ in range(50):
            backend.wait_cycle()
        assert np.linalg.norm(backend.read_state().tcp_linear_mps) < 1e-3
        with pytest.raises(ValueError, match="finite"):
            backend.command_twist(np.array([np.inf, 0.0, 0.0]), np.zeros(3))
    finally:
        backend.close()
        backend.close()  # idempotent
    with pytest.raises(BackendError, match="not connected"):
        backend.read_state()


def test_the_backend_is_registered_and_configurable_from_settings() -> None:
    assert BACKENDS.entry("mujoco")[0] is MujocoConfig
    config = parse_backend_config(
        {"type": "mujoco", "control_period_s": 0.004, "model": {"timestep_s": 0.002}}
    )
    assert isinstance(config, MujocoConfig) and config.substeps == 2
    assert config.scenario == Scenario.default()
    with pytest.raises(ValueError, match="extra"):
        parse_backend_config({"type": "mujoco", "no_such_field": 1})


def test_the_twin_extras() -> None:
    backend = MujocoBackend(MujocoConfig())
    backend.connect()
    try:
        scenario = Scenario.random(4, n_cubes=2)
        backend.reset(scenario)
        assert backend.sim.scenario == scenario
        assert set(backend.object_poses()) == {f"cube_{c.color}" for c in scenario.cubes} | {"box"}
        assert backend.task_status(scenario.cubes[0].color) == (False, False)
        frame = backend.render("wrist")
        assert frame.shape == (256, 256, 3)
        backend.reset()
        assert backend.sim.scenario == Scenario.default()
    finally:
        backend.close()
