"""``vlacell teleop``: drive the arm from a terminal's keyboard, for a host without a browser.

    vlacell teleop --cell default --bus.connect tcp/10.0.0.5:7447 --robot-url http://10.0.0.5:8003

The console's mapping and deadman (:mod:`vlacell.console.teleop`): W/S forward and back, A/D left and right,
R/F up and down, J/L roll, I/K pitch, Q/E yaw, the arrow keys for x and y, Space opens or closes the gripper,
Esc or X latches the e-stop, Ctrl-C or Ctrl-D quits. Full speed is one unit of the action mapping the robot
announces (``robot.info``), times ``--speed-fraction``.

A terminal reports key presses and their auto-repeats, never a release. So a key counts as held for
``hold_ms`` (150 ms) after its last press or repeat: holding it moves the arm continuously once the terminal's
auto-repeat starts (after its repeat delay, typically 250-500 ms, the first press moves for ``hold_ms`` only),
and letting go stops the arm ``hold_ms`` after the last repeat, with the same zero twist that expires on arrival
as the console's (the robot's own deadman stop follows). Quitting, an error or a lost bus stops the arm too.

At start the tool takes the arm (the robot's ``POST /authority`` teleop, over ``--robot-url``) and at exit gives
it back to the policy if it took it (``--keep-authority`` leaves it). Exit status: 0 after a clean quit, 1 when
the robot cannot be reached or the bus fails, 2 without a terminal.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import termios
import tty
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass, field

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from vlacell.console.teleop import STOP_TIMEOUT_MS, Deadman, PadFrame, Scales, TeleopTwist
from vlacell.contracts.messages import ControlAuthority, EstopCommand, RobotInfo, RobotState, TwistCommand
from vlacell.contracts.ports import local_url
from vlacell.contracts.reference import ActionMapping
from vlacell.contracts.topics import ROBOT_ESTOP, ROBOT_INFO, ROBOT_STATE, ROBOT_TWIST
from vlacell.core.bus import Bus
from vlacell.core.logs import configure_logging
from vlacell.core.settings import ServiceSettings, load_settings
from vlacell.tools.cli import say
from vlacell.tools.web import auth_headers, check_http_url

#: key -> (control, value) of a :class:`PadFrame` (the console's keyboard layout)
KEYS: dict[str, tuple[str, float]] = {
    "w": ("ly", -1.0), "s": ("ly", 1.0), "a": ("lx", -1.0), "d": ("lx", 1.0),
    "up": ("ly", -1.0), "down": ("ly", 1.0), "left": ("lx", -1.0), "right": ("lx", 1.0),
    "r": ("rt", 1.0), "f": ("lt", 1.0), "j": ("rx", -1.0), "l": ("rx", 1.0), "i": ("ry", -1.0), "k": ("ry", 1.0),
    "q": ("lb", 1.0), "e": ("rb", 1.0),
}  # fmt: skip
_ARROWS = {b"A": "up", b"B": "down", b"C": "right", b"D": "left"}


def parse_keys(data: bytes) -> list[str]:
    """Key names in a chunk of terminal input: letters lower-cased, ``up``/``down``/``left``/``right`` for the
    arrow keys' escape sequences, ``esc`` for a lone Escape, ``space``, ``quit`` for Ctrl-C / Ctrl-D."""
    keys: list[str] = []
    i = 0
    while i < len(data):
        byte = data[i : i + 1]
        if byte == b"\x1b":
            if data[i + 1 : i + 2] in (b"[", b"O") and data[i + 2 : i + 3] in _ARROWS:
                keys.append(_ARROWS[data[i + 2 : i + 3]])
                i += 3
                continue
            keys.append("esc")
        elif byte in (b"\x03", b"\x04"):
            keys.append("quit")
        elif byte == b" ":
            keys.append("space")
        elif byte.isalpha():
            keys.append(byte.decode("ascii").lower())
        i += 1
    return keys


@dataclass
class KeyHold:
    """Which keys count as held: each for ``hold_ns`` after its last press or repeat (a terminal has no key-up).
    Pure; times are monotonic nanoseconds."""

    hold_ns: int
    last_ns: dict[str, int] = field(default_factory=dict)
    gripper: str = "open"
    seq: int = 0

    def press(self, key: str, now_ns: int) -> str | None:
        """Take one key; returns ``"estop"`` or ``"quit"`` for those keys, else None."""
        if key in ("esc", "x"):
            return "estop"
        if key == "quit":
            return "quit"
        if key == "space":
            self.gripper = "closed" if self.gripper == "open" else "open"
        elif key in KEYS:
            self.last_ns[key] = now_ns
        return None

    def frame(self, now_ns: int) -> PadFrame:
        """The controls held at ``now_ns``, as the page would send them."""
        controls: dict[str, float] = {}
        for key, seen in self.last_ns.items():
            if now_ns - seen <= self.hold_ns:
                name, value = KEYS[key]
                controls[name] = max(-1.0, min(1.0, controls.get(name, 0.0) + value))
        self.seq += 1
        return PadFrame(seq=self.seq, lx=controls.get("lx", 0.0), ly=controls.get("ly", 0.0),
                        rx=controls.get("rx", 0.0), ry=controls.get("ry", 0.0), lt=controls.get("lt", 0.0),
                        rt=controls.get("rt", 0.0), lb=bool(controls.get("lb")), rb=bool(controls.get("rb")),
                        gripper="closed" if self.gripper == "closed" else "open", source="terminal")  # fmt: skip


class TeleopSettings(ServiceSettings):
    """The cell and bus to join (``--cell``, ``--bus.*``; environment ``VLACELL_TELEOP_*``) and the timing."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_TELEOP_")

    robot_url: str = local_url("robot")
    rate_hz: float = Field(default=20.0, ge=5.0, le=100.0)
    hold_ms: int = Field(
        default=150, ge=50, le=1000, description="a key counts as held this long after a repeat"
    )
    twist_timeout_ms: int = Field(default=100, ge=20, le=1000)
    speed_fraction: float = Field(default=1.0, gt=0.0, le=1.0)
    keep_authority: bool = Field(default=False, description="leave teleop with the arm at exit")


def set_authority(robot_url: str, authority: ControlAuthority, timeout_s: float = 5.0) -> str:
    """``POST /authority`` on the robot; returns the authority it answered. Raises ``OSError`` (unreachable) or
    ``ValueError`` (refused)."""
    body = json.dumps({"authority": authority.value}).encode()
    url = f"{check_http_url(robot_url)}/authority"
    headers = {"Content-Type": "application/json", **auth_headers()}
    request = urllib.request.Request(url, data=body, method="POST", headers=headers)  # noqa: S310 - checked
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:  # noqa: S310  # checked http(s)
            answer: str = json.loads(response.read())["authority"]
            return answer
    except urllib.error.HTTPError as exc:
        raise ValueError(f"the robot refused: HTTP {exc.code} {exc.read()[:200]!r}") from exc


async def run(settings: TeleopSettings, fd: int) -> int:
    """The teleop loop on terminal ``fd`` (already in cbreak mode) until quit."""
    bus = Bus(settings.bus, cell=settings.cell, service="teleop")
    await bus.open()
    keys: asyncio.Queue[bytes] = asyncio.Queue()
    loop = asyncio.get_running_loop()
    loop.add_reader(fd, lambda: keys.put_nowait(os.read(fd, 64)))
    twist_pub, estop_pub = bus.publisher(ROBOT_TWIST), bus.publisher(ROBOT_ESTOP)
    states, infos = bus.subscribe(ROBOT_STATE), bus.subscribe(ROBOT_INFO)
    hold = KeyHold(settings.hold_ms * 1_000_000)
    deadman = Deadman(settings.hold_ms * 1_000_000)
    info: RobotInfo | None = None
    state: RobotState | None = None
    clock = bus.clock

    def send(twist: TeleopTwist) -> None:
        timeout = STOP_TIMEOUT_MS if twist.stop else settings.twist_timeout_ms
        twist_pub.put(TwistCommand(header=twist_pub.header(), linear_mps=twist.linear_mps,
                                   angular_radps=twist.angular_radps, gripper_position_m=twist.gripper_position_m,
                                   timeout_ms=timeout))  # fmt: skip

    try:
        period = 1.0 / settings.rate_hz
        while True:
            while (data := keys.get_nowait() if not keys.empty() else None) is not None:
                for key in parse_keys(data):
                    action = hold.press(key, clock.monotonic_ns())
                    if action == "quit":
                        return 0
                    if action == "estop":
                        send(deadman.release())
                        estop_pub.put(
                            EstopCommand(header=estop_pub.header(), reason="e-stop key in vlacell teleop")
                        )
                        say("\r\ne-stop latched (reset it on the robot: POST /estop/reset)", err=True)
            while (received := infos.get_nowait()) is not None:
                info = received.message
            while (received_state := states.get_nowait()) is not None:
                state = received_state.message
            mapping = info.action_mapping if info is not None else ActionMapping()
            scales = Scales(mapping.linear_scale_mps, mapping.angular_scale_radps, mapping.gripper_open_m,
                            mapping.gripper_closed_m, settings.speed_fraction)  # fmt: skip
            twist = deadman.frame(hold.frame(clock.monotonic_ns()), clock.monotonic_ns(), scales)
            if twist is not None:
                send(twist)
            if state is not None:
                p, stop = state.tcp_position_m, "E-STOP" if state.estop_latched else ""
                say(f"\r{state.authority.value:>6} {state.mode.value:<6} tcp {p[0]:+.3f} {p[1]:+.3f} {p[2]:+.3f} m  "
                    f"gripper {hold.gripper:<6} {stop:<6}", err=True, end="")  # fmt: skip
            await asyncio.sleep(period)
    finally:
        send(deadman.release())
        loop.remove_reader(fd)
        await bus.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    settings = load_settings(TeleopSettings, argv, "vlacell teleop")
    configure_logging(settings.log_level, settings.log_format)
    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        say("vlacell teleop reads the keyboard of a terminal: run it in one (stdin is not a tty)", err=True)
        return 2
    try:
        before = set_authority(settings.robot_url, ControlAuthority.TELEOP)
    except (OSError, ValueError) as exc:
        say(f"cannot take the arm: {settings.robot_url}: {exc}", err=True)
        return 1
    say(f"teleop has the arm ({before}); W/S A/D R/F move, J/L I/K Q/E turn, Space gripper, Esc e-stop, "
        "Ctrl-C quits", err=True)  # fmt: skip
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        attrs = termios.tcgetattr(fd)
        attrs[3] &= ~termios.ISIG  # Ctrl-C arrives as a key: the loop stops the arm before it quits
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        status = asyncio.run(run(settings, fd))
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        say("", err=True)
        if not settings.keep_authority:
            try:
                set_authority(settings.robot_url, ControlAuthority.POLICY)
                say("the arm is the policy's again", err=True)
            except (OSError, ValueError) as exc:
                say(f"could not give the arm back to the policy: {exc}", err=True)
    return status
