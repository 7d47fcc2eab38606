"""Teleop mapping and deadman: every control moves the arm along its axis, the dead zone holds still, full
deflection is one unit of the robot's action mapping, and the deadman stops a quiet or released link."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from vlacell.console.teleop import (
    STOP,
    ZERO,
    Deadman,
    PadFrame,
    Scales,
    TeleopTwist,
    dead_zone,
    frame_twist,
    is_released,
    pad_action,
)

SCALES = Scales(linear_mps=0.15, angular_radps=0.25, gripper_open_m=0.025, gripper_closed_m=0.0)
MS = 1_000_000


@pytest.mark.parametrize(
    ("controls", "linear", "angular"),
    [
        ({"ly": -1.0}, (1, 0, 0), (0, 0, 0)),  # left stick up: away from the base
        ({"ly": 1.0}, (-1, 0, 0), (0, 0, 0)),
        ({"lx": -1.0}, (0, 1, 0), (0, 0, 0)),  # left stick left: to the robot's left (+y)
        ({"lx": 1.0}, (0, -1, 0), (0, 0, 0)),
        ({"rt": 1.0}, (0, 0, 1), (0, 0, 0)),  # right trigger: up
        ({"lt": 1.0}, (0, 0, -1), (0, 0, 0)),
        ({"rx": 1.0}, (0, 0, 0), (1, 0, 0)),  # right stick right: roll +
        ({"ry": -1.0}, (0, 0, 0), (0, 1, 0)),  # right stick up: pitch +
        ({"lb": True}, (0, 0, 0), (0, 0, 1)),  # left bumper: yaw +
        ({"rb": True}, (0, 0, 0), (0, 0, -1)),
        ({"lb": True, "rb": True}, (0, 0, 0), (0, 0, 0)),  # both bumpers cancel
        ({"lx": 0.09, "ly": -0.1, "rt": 0.05}, (0, 0, 0), (0, 0, 0)),  # inside the dead zone
    ],
    ids=[
        "fwd",
        "back",
        "left",
        "right",
        "up",
        "down",
        "roll",
        "pitch",
        "yaw+",
        "yaw-",
        "bumpers",
        "dead-zone",
    ],
)
def test_each_control_moves_along_its_axis(
    controls: dict[str, float], linear: tuple[int, ...], angular: tuple[int, ...]
) -> None:
    got_linear, got_angular = pad_action(PadFrame(seq=1, **controls))
    assert got_linear == pytest.approx(linear) and got_angular == pytest.approx(angular)


def test_the_dead_zone_rescales_the_rest_of_the_travel() -> None:
    assert dead_zone(0.1) == 0.0 and dead_zone(-0.1) == 0.0
    assert dead_zone(0.55) == pytest.approx(0.5) and dead_zone(-0.55) == pytest.approx(-0.5)
    assert dead_zone(1.0) == 1.0 and dead_zone(-1.0) == -1.0
    assert is_released(PadFrame(seq=1, lx=0.05, gripper="closed"))
    assert not is_released(PadFrame(seq=1, lb=True))


def test_full_deflection_is_one_unit_of_the_robot_s_mapping() -> None:
    twist = frame_twist(PadFrame(seq=1, ly=-1.0, rx=1.0, gripper="closed"), SCALES)
    assert twist.linear_mps == pytest.approx((0.15, 0.0, 0.0))
    assert twist.angular_radps == pytest.approx((0.25, 0.0, 0.0))
    assert twist.gripper_position_m == 0.0
    half = Scales(0.05, 0.25, 0.025, 0.0, speed_fraction=0.5)
    assert frame_twist(PadFrame(seq=1, ly=-1.0, gripper="open"), half).linear_mps == pytest.approx(
        (0.025, 0, 0)
    )
    assert frame_twist(PadFrame(seq=1, gripper="open"), half).gripper_position_m == 0.025
    assert frame_twist(PadFrame(seq=1), half).gripper_position_m is None


@pytest.mark.parametrize(
    "bad",
    [{"seq": 1, "lx": 1.5}, {"seq": 1, "lt": -0.2}, {"seq": -1}, {"seq": 1, "lx": float("nan")},
     {"seq": 1, "turbo": True}, {"seq": 1, "gripper": "half"}],
    ids=["stick-range", "trigger-range", "seq", "nan", "unknown-field", "gripper"],
)  # fmt: skip
def test_out_of_range_frames_are_refused(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        PadFrame.model_validate(bad)


def test_the_deadman_stops_a_link_that_went_quiet_once() -> None:
    deadman = Deadman(timeout_ns=100 * MS)
    moving = deadman.frame(PadFrame(seq=1, ly=-1.0), 0, SCALES)
    assert moving is not None and moving.moving
    assert deadman.check(100 * MS) is None, "not yet: exactly the timeout"
    assert deadman.check(101 * MS) is STOP
    assert deadman.check(200 * MS) is None, "stopped once"
    assert deadman.stops == 1
    assert (
        deadman.frame(PadFrame(seq=2), 300 * MS, SCALES) is None
    )  # at rest: nothing to send, nothing to stop
    assert deadman.check(1000 * MS) is None


def test_letting_go_of_a_moving_arm_is_a_stop_and_keeps_the_gripper_asked_for() -> None:
    deadman = Deadman(timeout_ns=100 * MS)
    assert deadman.frame(PadFrame(seq=1, ly=-1.0, gripper="closed"), 0, SCALES) == TeleopTwist(
        (0.15, 0.0, 0.0), ZERO, 0.0
    )
    let_go = deadman.frame(PadFrame(seq=2, gripper="closed"), 50 * MS, SCALES)
    assert let_go == TeleopTwist(ZERO, ZERO, 0.0, stop=True) and deadman.stops == 1
    still = deadman.frame(PadFrame(seq=3, gripper="closed"), 100 * MS, SCALES)
    assert still is None, (
        "held still afterwards: nothing (a zero twist would soften the robot's deadman stop)"
    )
    opened = deadman.frame(PadFrame(seq=4, gripper="open"), 150 * MS, SCALES)
    assert opened == TeleopTwist(ZERO, ZERO, 0.025), "positive control: a gripper change is sent while still"


def test_frames_out_of_order_are_dropped_and_release_always_stops() -> None:
    deadman = Deadman(timeout_ns=100 * MS)
    assert deadman.frame(PadFrame(seq=5, ly=-1.0), 0, SCALES) is not None
    assert deadman.frame(PadFrame(seq=4, ly=1.0), 10 * MS, SCALES) is None, "older than the one applied"
    assert deadman.frame(PadFrame(seq=5, ly=1.0), 10 * MS, SCALES) is None, "a repeat"
    assert deadman.release() is STOP and deadman.stops == 1
    assert deadman.release() is STOP and deadman.stops == 1, "a release while still counts no second stop"
    with pytest.raises(ValueError, match="positive"):
        Deadman(timeout_ns=0)
