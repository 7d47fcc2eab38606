"""The control loop on the MuJoCo twin: the deadman stops the simulated arm, per-camera rates hold."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Iterator

import numpy as np
import pytest

from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping
from vlacell.robot.backends.base import parse_backend_config
from vlacell.robot.backends.mujoco import MujocoBackend
from vlacell.robot.control import ControlLoop, Tick
from vlacell.robot.executor import ActionExecutor
from vlacell.robot.safety import SafetyLimits


@pytest.fixture
def twin() -> Iterator[tuple[MujocoBackend, ControlLoop, list[Tick]]]:
    backend = MujocoBackend(parse_backend_config({"type": "mujoco"}))  # type: ignore[arg-type]
    backend.connect()
    ticks: list[Tick] = []
    loop = ControlLoop(backend, SafetyLimits(), ActionExecutor(), ActionMapping(), ticks.append,
                       action_names=REFERENCE_ACTION_NAMES, realtime=False)  # fmt: skip
    yield backend, loop, ticks
    backend.close()


def test_watchdog_stops_the_twin_within_timeout_plus_one_period(
    twin: tuple[MujocoBackend, ControlLoop, list[Tick]],
) -> None:
    backend, loop, ticks = twin
    period_ns = int(backend.control_period_s * 1e9)
    for _ in range(25):  # teleop streaming 0.1 m/s along -x (towards the base) for 0.2 s
        with loop.mailbox.lock:
            loop.mailbox.twist = (np.array([-0.1, 0.0, 0.0]), np.zeros(3), None, 100)
        loop.tick()
        backend.wait_cycle()
    assert ticks[-1].result.twist.linear_mps[0] == pytest.approx(-0.1)
    last_command_ns = ticks[-1].state.stamp_ns
    for _ in range(40):  # commands cease: 320 ms
        loop.tick()
        backend.wait_cycle()
    after = ticks[25:]
    first_stop = next(t for t in after if any("watchdog" in r for r in t.result.reasons))
    assert first_stop.state.stamp_ns - last_command_ns <= 100_000_000 + period_ns
    at_rest = next(t for t in after if np.allclose(t.result.twist.linear_mps, 0))
    assert at_rest.state.stamp_ns - first_stop.state.stamp_ns <= period_ns * 2
    assert np.linalg.norm(after[-1].state.tcp_linear_mps) < 2e-3, "the simulated arm itself has stopped"
