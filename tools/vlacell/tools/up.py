"""``vlacell up``: the whole cell on this machine, each service its own process, until Ctrl-C.

Embedded Zenoh network (peers on loopback, no router, no docker), the MuJoCo twin as robot backend, its
cameras as camera sources, the scripted expert (or ``--policy-path DIR``) as policy, the recorder writing to
``--recordings-dir``, and the operator console (a web page: cameras, robot state, episodes, teleop, e-stop;
``--no-console`` leaves it out). ``--router`` adds a local router process (routed topology: the services are its
clients). ``--secure DIR`` is the secure cell on loopback: the router with mutual TLS and the topic table's
access control, every service its client under its own certificate, every control plane behind the token.
Ctrl-C (SIGINT), SIGTERM or SIGHUP stops every service (SIGINT each, SIGKILL after 5 s); the services
also die with this process when it is killed outright. A camera, policy, recorder or console that exits on its own is
restarted with backoff (1, 2, 4, 8, 16 s; at most 5 times, like compose's ``on-failure``); the robot never is
(a real arm's e-stop latch must not be cleared by a restart): when it exits, the cell stops, status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from vlacell.contracts.ports import OPTIONAL_SERVICES, SERVICES
from vlacell.tools.cli import say
from vlacell.tools.launch import DEFAULT_HTTP_PORTS, Cell, CellError, CellPlan, policy_action_mapping


def add_cell_arguments(parser: argparse.ArgumentParser) -> None:
    """The options ``vlacell up`` and ``vlacell demo`` share."""
    parser.add_argument("--cell", default="default", help="cell name: prefixes every key expression")
    parser.add_argument(
        "--router", action="store_true", help="start a local router; services are its clients"
    )
    parser.add_argument("--policy-path", type=Path, help="a LeRobot checkpoint directory (default: scripted)")
    parser.add_argument(
        "--policy-device", default=None, help="with --policy-path: cpu, cuda, mps (default auto)"
    )
    parser.add_argument("--policy-config", type=Path, metavar="FILE",
                        help="a runner file for the policy (e.g. the policy package's examples/"
                             "reference_smolvla.yaml); --policy-path replaces its checkpoint")  # fmt: skip
    parser.add_argument("--mapping", type=Path, metavar="FILE",
                        help="the policy's feature mapping (cameras, state, actions): a YAML/JSON file")  # fmt: skip
    parser.add_argument("--twin-cameras", choices=("default", "reference"), default="default",
                        help="reference: the reference cell's 16:9 cameras, the top one through the real "
                             "rotate + crop pipeline (1280x720 renders: slow on a CPU)")  # fmt: skip
    parser.add_argument("--secure", type=Path, metavar="DIR",
                        help="the secure cell: mutual TLS and the router's access control with DIR's "
                             "certificates, every control plane behind DIR's token (`vlacell security init "
                             "DIR` runs first for whatever DIR lacks)")  # fmt: skip
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("--ready-timeout-s", type=float, default=180.0)


def prepare_credentials(directory: Path) -> Path:
    """Make whatever ``directory`` lacks of the cell's credentials and point this process's own HTTP requests
    at its token (``VLACELL_HTTP_TOKEN_FILE``). Returns the directory, absolute. Raises ``ValueError`` /
    ``OSError`` when they cannot be made."""
    from vlacell.tools.security import TOKEN_FILE, init

    directory = directory.resolve()
    written = init(directory)
    if written:
        say(f"credentials: wrote {len(written)} files in {directory}")
    os.environ["VLACELL_HTTP_TOKEN_FILE"] = str(directory / TOKEN_FILE)
    return directory


def plan_from(
    args: argparse.Namespace, *, log_dir: Path, recordings_dir: Path, fixed_ports: bool
) -> CellPlan:
    """The launch plan the shared options describe."""
    policy: list[str] = []
    policy_path = args.policy_path
    if args.policy_config is not None:
        policy += ["--runner-file", str(args.policy_config.resolve())]
        if args.policy_path is not None:
            policy += ["--policy-path", str(args.policy_path.resolve())]
        else:
            policy_path = _runner_file_checkpoint(args.policy_config)
    elif args.policy_path is not None:
        runner = {"type": "lerobot", "policy_path": str(args.policy_path.resolve())}
        if args.policy_device:
            runner["device"] = args.policy_device
        policy += ["--runner", json.dumps(runner)]
    if args.mapping is not None:
        policy += ["--mapping-file", str(args.mapping.resolve())]
    mapping, source = policy_action_mapping(policy_path)
    say(f"action mapping: {mapping.linear_scale_mps:g} m/s, {mapping.angular_scale_radps:g} rad/s per unit, "
        f"{mapping.frame} frame (from {source})")  # fmt: skip
    ports = dict(DEFAULT_HTTP_PORTS) if fixed_ports else {}
    credentials = prepare_credentials(args.secure) if args.secure is not None else None
    if credentials is not None:
        say(
            f"secure cell: mutual TLS + access control with {credentials}; HTTP token {credentials}/http_token"
        )
    return CellPlan(cell=args.cell, router=args.router, http_ports=ports, log_dir=log_dir, credentials=credentials,
                    recordings_dir=recordings_dir, extra_args={"policy": tuple(policy)} if policy else {},
                    log_level=args.log_level, action_mapping=mapping, twin_cameras=args.twin_cameras)  # fmt: skip


def _runner_file_checkpoint(path: Path) -> Path | None:
    """The ``policy_path`` of a runner file (resolved against the working directory), if it names one."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return None  # the policy service reports the unreadable file
    value = data.get("policy_path") if isinstance(data, dict) else None
    return Path(value) if isinstance(value, str) else None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the cell until Ctrl-C; 0 on a clean stop, 1 if a service failed, 2 for bad arguments."""
    parser = argparse.ArgumentParser(prog="vlacell up", description=__doc__.split("\n")[0])
    add_cell_arguments(parser)
    parser.add_argument("--recordings-dir", type=Path, default=Path("recordings"))
    parser.add_argument("--log-dir", type=Path, default=Path("vlacell-logs"))
    parser.add_argument("--free-ports", action="store_true",
                        help="free HTTP ports instead of 8001-8005 (several cells on one host, tests)")  # fmt: skip
    parser.add_argument("--no-console", action="store_true", help="leave the operator console out")
    args = parser.parse_args(argv)
    plan = plan_from(
        args, log_dir=args.log_dir, recordings_dir=args.recordings_dir, fixed_ports=not args.free_ports
    )
    if not args.no_console:
        plan = dataclasses.replace(plan, services=(*plan.services, *OPTIONAL_SERVICES))
    cell = Cell(plan)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    status = 0
    restarts = Restarts()
    try:
        cell.start()
        say(f"starting cell {args.cell!r} ({', '.join(cell.launched)}); logs in {args.log_dir}/")
        cell.wait_ready(args.ready_timeout_s)
        say(ready_table(cell))
        say("Ctrl-C stops the cell.")
        while not stop.wait(0.5):
            for launched in cell.failed():
                code = launched.proc.returncode
                delay = restarts.next_delay(launched.name)
                if delay is None:
                    say(f"{launched.name} exited with {code} and is not restarted "
                        f"({restarts.why_not(launched.name)}):\n{launched.log_tail()}", err=True)  # fmt: skip
                    status = 1
                    stop.set()
                    break
                say(f"{launched.name} exited with {code}; restarting it in {delay:.0f} s "
                    f"(restart {restarts.count[launched.name]} of {MAX_RESTARTS})", err=True)  # fmt: skip
                if stop.wait(delay):
                    break
                cell.relaunch(launched.name)
    except CellError as exc:
        say(f"the cell did not come up: {exc}", err=True)
        status = 1
    finally:
        codes = cell.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    bad = {name: code for name, code in codes.items() if code != 0}
    say("stopped" + (f" (exit codes {bad})" if bad else ""))
    return status or (1 if bad else 0)


#: the signals that stop the cell (every child is stopped, then this process exits)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: services ``vlacell up`` restarts when they exit: never the robot (a real arm's e-stop latch must survive)
RESTARTABLE = frozenset({"camera", "policy", "recorder", "console"})
#: restarts per service before ``vlacell up`` gives up (like compose's ``on-failure:5``)
MAX_RESTARTS = 5


class Restarts:
    """Restart bookkeeping: exponential backoff (1, 2, 4, 8, 16 s), at most :data:`MAX_RESTARTS` per service."""

    def __init__(self) -> None:
        self.count: dict[str, int] = {}

    def next_delay(self, name: str) -> float | None:
        """Seconds to wait before restarting ``name``, or None when it must not be restarted."""
        if name not in RESTARTABLE or self.count.get(name, 0) >= MAX_RESTARTS:
            return None
        self.count[name] = self.count.get(name, 0) + 1
        return float(2 ** (self.count[name] - 1))

    def why_not(self, name: str) -> str:
        if name not in RESTARTABLE:
            return "the robot service is never restarted: its e-stop latch must not be cleared by a restart"
        return f"it already restarted {MAX_RESTARTS} times"


def ready_table(cell: Cell) -> str:
    """Where each service answers."""
    lines = [f"cell {cell.plan.cell!r} is up:"]
    for name in ("router", *SERVICES, *OPTIONAL_SERVICES):
        launched = cell.launched.get(name)
        if launched is not None:
            lines.append(f"  {name:<9} {launched.url}  (bus {cell.endpoint(name)})")
    console = cell.launched.get("console")
    if console is not None:
        lines.append(f"open the console: {console.url}/")
    recorder = cell.launched.get("recorder")
    if recorder is not None:
        lines.append(f"start an episode: vlacell episode --url {recorder.url} start --task "
                     f"'Pick up the green cube and put it in the blue box.'")  # fmt: skip
    return "\n".join(lines)
