"""The Robotiq Hand-E client against a simulated gripper on a real loopback TCP server."""

from __future__ import annotations

import contextlib
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from tests.services.robot.robotiq_server import RobotiqServer
from vlacell.robot.backends.base import BackendError
from vlacell.robot.backends.robotiq import GripperError, ObjectStatus, RobotiqGripper

FAST: dict[str, Any] = {"activation_s": 0.02, "min_rate": 2550.0, "max_rate": 25500.0}
STROKE = 0.025
ONE_REGISTER_M = STROKE / 255


@contextlib.contextmanager
def running(**options: Any) -> Iterator[RobotiqServer]:
    with RobotiqServer(**{**FAST, **options}) as server:
        yield server


def connected(server: RobotiqServer, timeout_s: float = 0.5, **options: Any) -> RobotiqGripper:
    gripper = RobotiqGripper(poll_s=0.002, **options)
    gripper.connect("127.0.0.1", server.port, timeout_s=timeout_s)
    return gripper


@pytest.fixture
def server() -> Iterator[RobotiqServer]:
    with running() as srv:
        yield srv


@pytest.fixture
def gripper(server: RobotiqServer) -> Iterator[RobotiqGripper]:
    client = connected(server)
    try:
        yield client
    finally:
        client.close()


@pytest.fixture
def active(server: RobotiqServer, gripper: RobotiqGripper) -> RobotiqGripper:
    gripper.activate(timeout_s=1.0)
    return gripper


# -- pure mapping (no sockets) -------------------------------------------------------------------------------


def test_metres_to_register_and_back_with_default_calibration() -> None:
    g = RobotiqGripper()
    assert g.m_to_register(0.0) == 255  # closed
    assert g.m_to_register(STROKE) == 0  # open
    assert g.m_to_register(0.010) == round(255 - 0.010 / STROKE * 255) == 153
    assert g.register_to_m(255) == 0.0
    assert g.register_to_m(0) == STROKE
    for register in (0, 1, 77, 128, 200, 254, 255):
        assert g.m_to_register(g.register_to_m(register)) == register


def test_calibrated_range_and_stroke_are_honoured_and_clamped() -> None:
    g = RobotiqGripper(stroke_m=0.020, min_register=10, max_register=230)
    assert g.m_to_register(0.020) == 10
    assert g.m_to_register(0.0) == 230
    assert g.m_to_register(0.010) == 120
    assert g.register_to_m(120) == pytest.approx(0.010)
    assert g.register_to_m(3) == 0.020  # beyond the calibrated open end: clamped
    assert g.register_to_m(250) == 0.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"stroke_m": 0.0},
        {"stroke_m": math.nan},
        {"min_register": 200, "max_register": 100},
        {"max_register": 256},
    ],
)
def test_invalid_configuration_raises_value_error(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=r"\w"):  # each a different reason; that one is raised is the point
        RobotiqGripper(**kwargs)


def test_gripper_error_is_a_backend_error_and_commands_need_a_connection() -> None:
    assert issubclass(GripperError, BackendError)
    with pytest.raises(GripperError, match="not connected"):
        RobotiqGripper().fault()


# -- activation ----------------------------------------------------------------------------------------------


@pytest.mark.integration
def test_activation_resets_then_activates_and_waits_for_sta_3(
    server: RobotiqServer, gripper: RobotiqGripper
) -> None:
    assert not gripper.is_active()
    start = time.monotonic()
    gripper.activate(timeout_s=1.0)
    assert time.monotonic() - start >= server.activation_s
    assert gripper.is_active()
    assert gripper.fault() == 0
    sets = [c for c in server.commands if c.startswith("SET")]
    assert sets == ["SET ACT 0", "SET GTO 0 ATR 0", "SET ACT 1"]
    log = server.commands
    assert log.index("SET ACT 1") > log.index("GET STA", log.index("SET GTO 0 ATR 0"))  # waited for STA 0

    before = len(server.commands)
    gripper.activate()  # already active: no reset
    assert server.commands[before:] == ["GET STA"]


@pytest.mark.integration
def test_activation_timeout_names_the_state() -> None:
    with running(activation_s=10.0) as server:
        gripper = connected(server)
        with pytest.raises(
            GripperError, match=r"timed out waiting for activation \(STA 3\) \(STA 1, FLT 0\)"
        ):
            gripper.activate(timeout_s=0.1)
        gripper.close()


@pytest.mark.integration
def test_activation_fault_is_reported() -> None:
    with running(activation_fault=0x0D) as server:
        gripper = connected(server)
        with pytest.raises(GripperError, match="activation failed with fault FLT=0x0d"):
            gripper.activate(timeout_s=1.0)
        gripper.close()


@pytest.mark.integration
def test_a_move_before_activation_is_refused_by_the_gripper(gripper: RobotiqGripper) -> None:
    gripper.move(0.01)
    with pytest.raises(GripperError, match=r"request echo PRE 153 .*FLT 7"):
        gripper.wait_for_motion(timeout_s=0.1)


# -- motion --------------------------------------------------------------------------------------------------


@pytest.mark.integration
def test_move_open_close_round_trip(server: RobotiqServer, active: RobotiqGripper) -> None:
    assert active.move(0.010, speed=200, force=100) == 153
    assert server.commands[-1] == "SET POS 153 SPE 200 FOR 100 GTO 1"
    assert active.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
    assert active.position_register() == 153
    assert active.position_m() == pytest.approx(0.010, abs=ONE_REGISTER_M)

    assert active.open() == 0
    assert server.commands[-1] == "SET POS 0 SPE 255 FOR 150 GTO 1"
    assert active.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
    assert active.position_m() == STROKE

    assert active.close_fingers(speed=10, force=20) == 255
    assert server.commands[-1] == "SET POS 255 SPE 10 FOR 20 GTO 1"
    assert active.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
    assert active.position_m() == 0.0
    assert active.object_status() is ObjectStatus.AT_TARGET


@pytest.mark.integration
def test_motion_rate_follows_speed() -> None:
    with running(min_rate=255.0, max_rate=25500.0) as server:  # SPE 0: a full stroke takes 1 s
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        gripper.close_fingers(speed=0)
        time.sleep(0.02)
        assert gripper.object_status() is ObjectStatus.MOVING
        assert 0 < gripper.position_register() < 255
        gripper.open(speed=255)
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
        assert gripper.position_register() == 0
        gripper.close()


@pytest.mark.integration
def test_closing_on_an_object_reports_gripped_and_the_width() -> None:
    with running(object_at=180) as server:
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        gripper.open()
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
        gripper.close_fingers()
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.GRIPPED
        assert gripper.object_status() is ObjectStatus.GRIPPED
        assert gripper.position_register() == 180
        assert gripper.position_m() == pytest.approx((255 - 180) / 255 * STROKE)
        gripper.open()  # releasing moves away from the object freely
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
        gripper.close()


@pytest.mark.integration
def test_opening_into_an_object_reports_stopped_opening() -> None:
    with running(inner_object_at=60) as server:
        server.set_position(255)
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        gripper.open()
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.STOPPED_OPENING
        assert gripper.position_register() == 60
        gripper.close()


@pytest.mark.integration
def test_calibration_records_the_mechanical_limits_and_is_used_by_the_mapping() -> None:
    with running(open_limit=6, closed_limit=248) as server:
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        assert gripper.calibrate(timeout_s=1.0) == (6, 248)
        assert gripper.move(STROKE) == 6
        assert gripper.move(0.0) == 248
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
        assert gripper.position_m() == 0.0
        gripper.close()


@pytest.mark.integration
def test_calibration_with_an_object_in_the_way_fails() -> None:
    with running(object_at=100) as server:
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        with pytest.raises(GripperError, match="moving to 255 ended GRIPPED"):
            gripper.calibrate(timeout_s=1.0)
        assert (gripper.min_register, gripper.max_register) == (0, 255)
        gripper.close()


# -- invalid inputs send nothing -----------------------------------------------------------------------------

BAD_CALLS: list[tuple[str, Callable[[RobotiqGripper], object]]] = [
    ("nan", lambda g: g.move(math.nan)),
    ("inf", lambda g: g.move(math.inf)),
    ("negative", lambda g: g.move(-0.0001)),
    ("beyond stroke", lambda g: g.move(STROKE + 0.0001)),
    ("bool position", lambda g: g.move(True)),
    ("string position", lambda g: g.move("0.01")),  # type: ignore[arg-type]
    ("speed 256", lambda g: g.move(0.01, speed=256)),
    ("force -1", lambda g: g.move(0.01, force=-1)),
    ("float speed", lambda g: g.move(0.01, speed=1.5)),  # type: ignore[arg-type]
    ("register 300", lambda g: g.move_register(300)),
    ("open speed", lambda g: g.open(speed=999)),
    ("close force", lambda g: g.close_fingers(force=-5)),
    ("calibration", lambda g: g.set_calibration(100, 100)),
]


@pytest.mark.integration
@pytest.mark.parametrize("call", [c for _, c in BAD_CALLS], ids=[name for name, _ in BAD_CALLS])
def test_invalid_input_raises_value_error_and_sends_nothing(
    server: RobotiqServer, active: RobotiqGripper, call: Callable[[RobotiqGripper], object]
) -> None:
    before = server.commands
    with pytest.raises(ValueError, match=r"\w"):  # each a different reason; nothing sent is the point
        call(active)
    assert active.fault() == 0  # a round trip, so anything sent before it would be logged by now
    assert server.commands == [*before, "GET FLT"]


# -- wire errors ---------------------------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.parametrize(
    ("mode", "message"),
    [
        pytest.param(
            "garbage",
            r"unexpected reply to 'GET POS': b'\\x00\\x7f\?\?' \(expected 'POS <0..255>'\)",
            id="garbage",
        ),
        pytest.param(
            "wrong_var",
            r"unexpected reply to 'GET POS': b'STA 0' \(expected 'POS <0..255>'\)",
            id="wrong_var",
        ),
        pytest.param("non_integer", r"unexpected reply to 'GET POS': b'POS 1.5e3'", id="non_integer"),
        pytest.param("drop", r"connection closed by the server after 'GET POS' \(received b''\)", id="drop"),
        pytest.param("silent", r"'GET POS' failed: no reply within 0.1 s \(received b''\)", id="silent"),
    ],
)
def test_bad_replies_raise_with_request_and_reply_and_close(
    server: RobotiqServer, mode: str, message: str
) -> None:
    gripper = connected(server, timeout_s=0.1)
    server.fault_mode = mode  # type: ignore[assignment]
    with pytest.raises(GripperError, match=message):
        gripper.position_register()
    server.fault_mode = None
    with pytest.raises(GripperError, match="not connected"):
        gripper.position_register()  # the pairing of replies is lost: the connection was closed
    gripper.connect("127.0.0.1", server.port, timeout_s=0.1)
    assert gripper.position_register() == 0
    assert server.connections == 2
    gripper.close()


@pytest.mark.integration
def test_a_set_that_is_not_acknowledged_raises(server: RobotiqServer, gripper: RobotiqGripper) -> None:
    server.fault_mode = "garbage"
    with pytest.raises(GripperError, match=r"unexpected reply to 'SET POS 255 SPE 255 FOR 150 GTO 1'"):
        gripper.close_fingers()


@pytest.mark.integration
def test_extra_data_after_a_reply_is_detected() -> None:
    with running(terminator=b"\n") as server:
        gripper = connected(server)
        server.fault_mode = "extra"
        with pytest.raises(
            GripperError, match=r"unexpected extra data after the reply to 'GET STA': b'STA 0\\n'"
        ):
            gripper.is_active()


@pytest.mark.integration
def test_emergency_stop_question_mark_raises_but_keeps_the_connection(
    server: RobotiqServer, gripper: RobotiqGripper
) -> None:
    server.fault_mode = "estop"
    with pytest.raises(GripperError, match=r"answered '\?'.*emergency stop"):
        gripper.position_m()
    server.fault_mode = None
    assert gripper.position_m() == STROKE


@pytest.mark.integration
@pytest.mark.parametrize("terminator", [b"", b"\n", b"\r\n"], ids=["bare", "lf", "crlf"])
def test_reply_framing_with_and_without_terminators_and_fragmented(terminator: bytes) -> None:
    with running(terminator=terminator) as server:
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        server.fault_mode = "fragment"  # each reply arrives one byte at a time
        assert gripper.move(0.0) == 255
        server.fault_mode = None
        assert gripper.wait_for_motion(timeout_s=1.0) is ObjectStatus.AT_TARGET
        server.fault_mode = "fragment"
        assert gripper.position_register() == 255
        gripper.close()


@pytest.mark.integration
def test_connect_to_a_closed_port_raises() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(GripperError, match=f"cannot connect to the gripper server at 127.0.0.1:{port}"):
        RobotiqGripper().connect("127.0.0.1", port, timeout_s=0.2)


# -- threading -----------------------------------------------------------------------------------------------


def _hammer(gripper: RobotiqGripper, rounds: int) -> tuple[list[int], list[int], list[BaseException]]:
    """Two threads reading SPE and FOR at the same moments; returns what each read and any errors."""
    barrier = threading.Barrier(2)
    reads: tuple[list[int], list[int]] = ([], [])
    errors: list[BaseException] = []

    def reader(var: str, out: list[int]) -> None:
        try:
            for _ in range(rounds):
                barrier.wait(timeout=2.0)
                out.append(gripper._get(var))
        except GripperError as exc:
            errors.append(exc)
            barrier.abort()
        except threading.BrokenBarrierError:
            pass  # the other reader failed and aborted the barrier; its error is recorded

    threads = [threading.Thread(target=reader, args=args) for args in (("SPE", reads[0]), ("FOR", reads[1]))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(5.0)
    return reads[0], reads[1], errors


@pytest.mark.integration
def test_concurrent_requests_from_two_threads_are_serialised() -> None:
    with running(reply_delay_s=0.002) as server:
        gripper = connected(server)
        gripper.activate(timeout_s=1.0)
        gripper.move(0.02, speed=200, force=100)
        spe, force, errors = _hammer(gripper, rounds=20)
        assert errors == []
        assert spe == [200] * 20
        assert force == [100] * 20
        assert server.overlaps == 0  # no request was ever sent before the previous reply came back
        gripper.close()


@pytest.mark.integration
def test_without_the_lock_requests_overlap_which_the_server_detects() -> None:
    """The control for the test above: the same load with the lock removed does interleave."""
    with running(reply_delay_s=0.02) as server:  # 20 ms for the second thread to send its request
        gripper = connected(server)
        gripper.move_register(0, speed=200, force=100)
        gripper._lock = contextlib.nullcontext()  # type: ignore[assignment]
        _hammer(gripper, rounds=10)
        assert server.overlaps > 0
        gripper.close()
