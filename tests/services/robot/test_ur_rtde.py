"""The real-UR backend against a fake implementing the ur_rtde interface (and a real one, `hardware`)."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest

from tests.services.robot.fake_rtde import FakeControl, FakeController, FakeReceive
from tests.services.robot.robotiq_server import RobotiqServer
from vlacell.core.clock import ManualClock
from vlacell.robot import kinematics
from vlacell.robot.backends.base import BackendError, make_backend
from vlacell.robot.backends.ur_rtde import UrRtdeBackend, UrRtdeConfig


def make(gripper: bool = False, **overrides: object) -> tuple[UrRtdeBackend, FakeController]:
    clock = ManualClock()
    controller = FakeController(clock)
    config = UrRtdeConfig(host="ur.invalid", gripper_enabled=gripper, **overrides)
    backend = UrRtdeBackend(
        config,
        control_factory=lambda host, hz: FakeControl(controller),
        receive_factory=lambda host, hz: FakeReceive(controller),
        clock=clock,
    )
    return backend, controller


@pytest.fixture
def ur() -> Iterator[tuple[UrRtdeBackend, FakeController]]:
    backend, controller = make()
    backend.connect()
    yield backend, controller
    backend.close()


def test_connect_arms_the_watchdog(ur: tuple[UrRtdeBackend, FakeController]) -> None:
    backend, controller = ur
    assert controller.watchdog_hz == 10.0
    assert backend.control_period_s == pytest.approx(0.002)


def test_state_maps_pose_and_jacobian(ur: tuple[UrRtdeBackend, FakeController]) -> None:
    backend, controller = ur
    state = backend.read_state()
    expected = kinematics.forward(controller.q, np.array([0, 0, 0.15]))
    np.testing.assert_allclose(state.tcp_position_m, expected[:3, 3], atol=1e-9)
    np.testing.assert_allclose(
        state.tcp_orientation_xyzw, kinematics.matrix_to_quat_xyzw(expected[:3, :3]), atol=1e-9
    )
    assert state.tcp_orientation_xyzw[3] >= 0
    assert state.jacobian.shape == (6, 6)
    assert not state.protective_stop


def test_speedl_each_cycle_moves_the_tcp_and_kicks_the_watchdog(
    ur: tuple[UrRtdeBackend, FakeController],
) -> None:
    backend, controller = ur
    start = backend.read_state().tcp_position_m.copy()
    for _ in range(250):  # 0.5 s at 500 Hz
        backend.command_twist(np.array([0.05, 0.0, 0.0]), np.zeros(3))
        backend.wait_cycle()
    moved = backend.read_state().tcp_position_m - start
    assert moved[0] == pytest.approx(0.025, rel=0.05)
    assert abs(moved[1]) < 1e-3 and abs(moved[2]) < 1e-3
    xd, acc, period = controller.speedl_args[-1]
    assert xd == [0.05, 0, 0, 0, 0, 0] and period == pytest.approx(0.002) and acc == 0.5
    assert not controller.watchdog_tripped


def test_controller_watchdog_stops_the_arm_when_the_service_stops_kicking(
    ur: tuple[UrRtdeBackend, FakeController],
) -> None:
    backend, controller = ur
    backend.command_twist(np.array([0.05, 0.0, 0.0]), np.zeros(3))
    for _ in range(60):  # 120 ms without a kick: longer than 1 / 10 Hz
        backend.wait_cycle()
    assert controller.watchdog_tripped
    assert np.allclose(backend.read_state().tcp_linear_mps, 0.0)


def test_protective_stop_is_reported_and_never_cleared_by_the_backend(
    ur: tuple[UrRtdeBackend, FakeController],
) -> None:
    backend, controller = ur
    controller.protective = True
    assert backend.read_state().protective_stop
    backend.command_twist(np.array([0.05, 0.0, 0.0]), np.zeros(3))  # no speedL while stopped, no error
    assert "speedL" not in controller.calls
    backend.wait_cycle()
    assert backend.read_state().protective_stop


def test_connection_failure_is_a_backend_error() -> None:
    def refuse(host: str, hz: float) -> object:
        raise RuntimeError("One of the RTDE input registers is already in use!")

    backend = UrRtdeBackend(UrRtdeConfig(host="ur.invalid", gripper_enabled=False), control_factory=refuse,
                            receive_factory=refuse)  # fmt: skip
    with pytest.raises(BackendError, match=r"cannot connect to the UR controller at ur\.invalid"):
        backend.connect()


def test_a_missing_ur_rtde_library_is_a_backend_error_that_names_the_python(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Python 3.13 has no ur_rtde wheel (the robot extra leaves it out there): the backend says so at connect."""
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # `import rtde_control` now raises ImportError
    backend = UrRtdeBackend(UrRtdeConfig(host="ur.invalid", gripper_enabled=False))
    with pytest.raises(
        BackendError, match=r"ur_rtde library is not installed for Python 3\.\d+.*Python 3\.12"
    ):
        backend.connect()


def test_registry_builds_the_backend_and_rejects_unknown_names() -> None:
    assert isinstance(make_backend(UrRtdeConfig(host="x", gripper_enabled=False)), UrRtdeBackend)
    from vlacell.robot.backends.base import UnknownBackendError, parse_backend_config

    with pytest.raises(UnknownBackendError, match=r"unknown robot backend 'kuka'.*mujoco.*ur_rtde"):
        parse_backend_config({"type": "kuka"})


@pytest.mark.integration
def test_gripper_commands_reach_the_urcap_socket() -> None:
    with RobotiqServer(activation_s=0.05) as server:
        backend, _ = make(
            gripper=True, gripper_host="127.0.0.1", gripper_port=server.port, gripper_poll_hz=50
        )
        backend.connect()
        try:
            backend.command_gripper(0.0)  # close
            for _ in range(200):
                if backend.read_state().gripper_position_m < 0.002:
                    break
                time.sleep(0.01)
            assert backend.read_state().gripper_position_m < 0.002
            assert any(cmd.startswith("SET") and "POS 255" in cmd for cmd in server.commands)
        finally:
            backend.close()


@pytest.mark.hardware
def test_real_controller_reads_state_and_holds() -> None:
    """Needs a UR e-series controller in remote control at VLACELL_TEST_UR_HOST, with its Robotiq URCap."""
    host = os.environ.get("VLACELL_TEST_UR_HOST")
    if not host:
        pytest.skip("set VLACELL_TEST_UR_HOST to the controller's address to run against real hardware")
    backend = UrRtdeBackend(UrRtdeConfig(host=host))
    backend.connect()
    try:
        state = backend.read_state()
        expected = kinematics.forward(state.joint_positions_rad, np.array(backend.config.tcp_offset_m))
        np.testing.assert_allclose(state.tcp_position_m, expected[:3, 3], atol=2e-3)
        for _ in range(50):
            backend.command_twist(np.zeros(3), np.zeros(3))
            backend.wait_cycle()
        assert not backend.read_state().protective_stop
    finally:
        backend.close()
