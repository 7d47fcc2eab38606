"""``vlacell teleop``: terminal keys become the console's pad frames (held while they repeat), and the tool,
driven through a real pseudo-terminal, takes the arm, moves it, stops it when the keys stop, and gives it back."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
import time
from typing import Any

import httpx
import pytest

from tests.conftest import REPO, Processes, wait_http
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.teleop import KeyHold, parse_keys

MS = 1_000_000


@pytest.mark.parametrize(
    ("data", "keys"),
    [
        (b"w", ["w"]),
        (b"WaSd", ["w", "a", "s", "d"]),
        (b"\x1b[A\x1b[D", ["up", "left"]),
        (b"\x1bOB", ["down"]),
        (b"\x1b", ["esc"]),
        (b" x", ["space", "x"]),
        (b"\x03", ["quit"]),
        (b"\x04", ["quit"]),
        (b"1\t", []),
    ],
    ids=["letter", "case", "arrows", "ss3-arrow", "escape", "space-x", "ctrl-c", "ctrl-d", "ignored"],
)
def test_terminal_input_parses_into_keys(data: bytes, keys: list[str]) -> None:
    assert parse_keys(data) == keys


def test_a_key_is_held_while_it_repeats_and_let_go_after_the_hold() -> None:
    hold = KeyHold(hold_ns=150 * MS)
    assert hold.press("w", 0) is None
    assert hold.frame(100 * MS).ly == -1.0
    hold.press("w", 130 * MS)  # an auto-repeat
    assert hold.frame(280 * MS).ly == -1.0
    assert hold.frame(281 * MS).ly == 0.0, "150 ms after the last repeat: let go"
    hold.press("w", 300 * MS)
    hold.press("s", 300 * MS)
    assert hold.frame(310 * MS).ly == 0.0, "opposite keys cancel"
    hold.press("q", 400 * MS)
    assert hold.frame(410 * MS).lb and not hold.frame(410 * MS).rb
    assert hold.frame(410 * MS).gripper == "open"
    hold.press("space", 420 * MS)
    assert hold.frame(430 * MS).gripper == "closed"
    assert (
        hold.press("esc", 0) == "estop" and hold.press("x", 0) == "estop" and hold.press("quit", 0) == "quit"
    )
    frames = [hold.frame(500 * MS) for _ in range(3)]
    assert [f.seq for f in frames] == sorted({f.seq for f in frames}), "sequence numbers increase"


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_the_terminal_tool_takes_moves_stops_and_gives_back_the_arm(
    endpoint: str, cell: str, processes: Processes
) -> None:
    port = free_tcp_port()
    robot, log = processes.start("-m", "vlacell.tools.cli", "robot", "--cell", cell, "--bus.listen", endpoint,
                                 "--no-bus.multicast-scouting", "--http-port", str(port), "--no-publish-cameras",
                                 name="robot")  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    wait_http(f"{url}/readyz", proc=robot, log=log, timeout_s=60)
    http = httpx.Client(base_url=url, timeout=10)

    def state() -> dict[str, Any]:
        body: dict[str, Any] = http.get("/state").json()
        return body

    master, slave = pty.openpty()
    tool = subprocess.Popen(
        [sys.executable, "-m", "vlacell.tools.cli", "teleop", "--cell", cell, "--bus.connect", endpoint,
         "--no-bus.multicast-scouting", "--robot-url", url],
        stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO, env={**os.environ},
    )  # fmt: skip
    os.close(slave)
    try:
        deadline = time.monotonic() + 30
        while state()["authority"] != "teleop":
            assert tool.poll() is None and time.monotonic() < deadline, (
                tool.stderr.read() if tool.stderr else ""
            )
            time.sleep(0.1)
        time.sleep(1.5)  # the tool's bus session finds the robot's
        start = state()["tcp_position_m"]
        end = time.monotonic() + 1.0
        while time.monotonic() < end:  # "w" held down: the terminal repeats it about 30 times a second
            os.write(master, b"w")
            time.sleep(0.033)
        moving = state()
        # full speed: one unit of the robot's mapping (a plain robot: the reference's 0.05 m/s)
        assert moving["mode"] == "twist" and moving["applied_linear_mps"][0] == pytest.approx(
            0.05, abs=1e-6
        ), moving
        assert moving["tcp_position_m"][0] - start[0] > 0.03
        t0 = time.monotonic()
        while max(abs(v) for v in state()["applied_linear_mps"]) > 1e-6:
            assert time.monotonic() - t0 < 2.0, "the arm kept moving after the key stopped repeating"
            time.sleep(0.005)
        stopped_after_s = time.monotonic() - t0
        assert stopped_after_s < 0.150 + 0.100, f"{stopped_after_s * 1000:.0f} ms: the hold plus the watchdog"
        os.write(master, b"\x03")  # Ctrl-C: quit
        assert tool.wait(15) == 0
        assert state()["authority"] == "policy", "given back at exit"
    finally:
        if tool.poll() is None:
            tool.kill()
            tool.wait()
        os.close(master)
        http.close()
