"""Launch a whole cell on one machine: every service its own process, on an embedded Zenoh network.

Used by ``vlacell up``, ``vlacell demo``, the benchmarks and the end-to-end tests, so all of them run the cell
exactly the same way: ``python -m vlacell.tools.cli <service> ...`` per service, the MuJoCo twin as robot backend and
its device streams as camera sources.

Topologies:
- ``peer`` (default): every service is a Zenoh peer listening on its own loopback TCP port and connecting to
  the ports of the services started before it (a full mesh, multicast scouting off: nothing leaves the host).
- ``router``: a ``vlacell router`` process listens on one port; every service connects to it as a client.

Threading: not thread-safe; one owner starts and stops the cell. :meth:`Cell.stop` is safe to call twice.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from vlacell.contracts.ports import HTTP_PORTS, OPTIONAL_SERVICES, SERVICES
from vlacell.contracts.reference import TWIN_ACTION_MAPPING, ActionMapping
from vlacell.core.lifecycle import PARENT_ENV, normal_scheduling
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.status import http_get

log = logging.getLogger(__name__)

#: default HTTP ports of the router and the services (their settings' defaults; ``vlacell status`` asks these)
DEFAULT_HTTP_PORTS: dict[str, int] = {
    name: HTTP_PORTS[name] for name in ("router", *SERVICES, *OPTIONAL_SERVICES)
}
#: the scripted expert plans in units of 0.15 m/s per normalised action; the twin's robot scales alike
TWIN_LINEAR_SCALE_MPS = TWIN_ACTION_MAPPING.linear_scale_mps


def policy_action_mapping(policy_path: Path | None) -> tuple[ActionMapping, str]:
    """The action mapping a cell's robot should apply for this policy, and where it comes from: the scripted
    expert's twin scale without a checkpoint; a checkpoint's ``vlacell_conventions.json`` (or its dataset's);
    else the reference's (0.05 m/s, 0.25 rad/s), the scale of the reference's released model. Raises
    ``ValueError`` for a conventions file that does not validate."""
    if policy_path is None:
        return TWIN_ACTION_MAPPING, "the scripted expert's twin scale"
    from vlacell.policy.features import find_conventions  # light: pydantic only, no torch

    found = find_conventions(policy_path.expanduser().resolve())
    if found is None:
        return ActionMapping(), f"the reference's ({policy_path} has no vlacell_conventions.json)"
    conventions, where = found
    return conventions.action_mapping, str(where)


class CellError(RuntimeError):
    """A service of the cell did not start or did not become ready; the message has its log's tail."""


def twin_camera_config(preset: str = "default") -> Path:
    """The camera service configuration that reads the twin's three device streams (``reference``: through the
    reference cell's top-camera pipeline)."""
    import vlacell.camera

    name = "twin_reference.yaml" if preset == "reference" else "twin.yaml"
    return Path(vlacell.camera.__file__).resolve().parent / "examples" / name


@dataclass(frozen=True)
class CellPlan:
    """What to start. Extra arguments are appended to each service's command line (they win)."""

    cell: str = "default"
    services: tuple[str, ...] = SERVICES
    router: bool = False
    http_ports: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_HTTP_PORTS))
    bus_ports: dict[str, int] | None = None  # None: free loopback ports
    log_dir: Path = Path("vlacell-logs")
    recordings_dir: Path = Path("recordings")
    extra_args: dict[str, tuple[str, ...]] = field(default_factory=dict)
    log_level: str = "INFO"
    #: the twin's simulated time is the cell's time (every service follows ``cell.clock``), or the host's
    clock: str = "cell"
    #: the twin runs as fast as the cores allow and holds its time while a requested chunk is late
    lockstep: bool = False
    #: what the robot applies to normalised actions (and the policy is checked against): the scripted expert's
    #: twin scale by default; a checkpoint's own (:func:`policy_action_mapping`) with ``--policy-path``
    action_mapping: ActionMapping = TWIN_ACTION_MAPPING
    #: the twin's cameras: ``default`` (256 x 256 each, upright) or ``reference`` (the reference cell's 16:9
    #: sensors, the top one turned and put through the real rotate + crop pipeline)
    twin_cameras: str = "default"
    #: a ``vlacell security init`` directory: the secure cell. A router (mutual TLS on loopback, the topic
    #: table's access control) with every service its client under its own certificate, and every control
    #: plane behind the directory's bearer token
    credentials: Path | None = None

    @property
    def routed(self) -> bool:
        """Whether a router is started (asked for, or the secure cell's)."""
        return self.router or self.credentials is not None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.services) - set(SERVICES) - set(OPTIONAL_SERVICES))
        if unknown:
            raise ValueError(f"unknown services {unknown}; the cell has {list(SERVICES + OPTIONAL_SERVICES)}")
        if self.twin_cameras not in ("default", "reference"):
            raise ValueError(f"twin_cameras is default or reference, got {self.twin_cameras!r}")


def service_args(name: str, plan: CellPlan) -> list[str]:
    """The service-specific arguments ``vlacell up`` gives ``name`` (before ``plan.extra_args``)."""
    if name == "robot":
        lockstep = ["--lockstep", "--no-realtime"] if plan.lockstep else []
        cameras: list[str] = []
        if plan.twin_cameras == "reference":
            from vlacell.robot.twin.model import TwinModelConfig  # light: pydantic; mujoco is imported lazily

            model = TwinModelConfig.reference_cell().model_dump(mode="json")
            cameras = ["--backend", json.dumps({"type": "mujoco", "model": model})]
        return ["--action-mapping", plan.action_mapping.model_dump_json(), *cameras, *lockstep]
    if name == "policy":
        return ["--robot-action-mapping", plan.action_mapping.model_dump_json()]
    if name == "camera":
        return ["--config-file", str(twin_camera_config(plan.twin_cameras))]
    if name == "recorder":
        return ["--recordings-dir", str(plan.recordings_dir)]
    return []


@dataclass
class Launched:
    """One running service process."""

    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes]
    log_path: Path
    http_port: int

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError as exc:
            return f"(log unreadable: {exc})"


class Cell:
    """A running cell. Construct with a plan, then :meth:`start`, :meth:`wait_ready`, :meth:`stop`."""

    def __init__(self, plan: CellPlan) -> None:
        self.plan = plan
        self.launched: dict[str, Launched] = {}
        names = (["router"] if plan.routed else []) + list(plan.services)
        given = plan.bus_ports or {}
        self.bus_ports = {name: given.get(name) or free_tcp_port() for name in names}

    def endpoint(self, name: str) -> str:
        proto = "tls" if self.plan.credentials is not None else "tcp"
        return f"{proto}/127.0.0.1:{self.bus_ports[name]}"

    def bus_settings(self) -> BusSettings:
        """Settings for a tool's own session joining this cell's network (a client of the router, or a peer;
        in the secure cell it presents the certificate of its own identity)."""
        if self.plan.routed:
            return BusSettings(
                mode=ZenohMode.CLIENT, connect=(self.endpoint("router"),), multicast_scouting=False,
                credentials=self.plan.credentials,
            )  # fmt: skip
        return BusSettings(
            connect=tuple(self.endpoint(n) for n in self.plan.services), multicast_scouting=False
        )

    def token_file(self) -> Path | None:
        """The secure cell's bearer token file (None: the control planes are open on loopback)."""
        if self.plan.credentials is None:
            return None
        from vlacell.tools.security import TOKEN_FILE

        return self.plan.credentials / TOKEN_FILE

    def _bus_args(self, name: str, earlier: list[str]) -> list[str]:
        secure = [] if self.plan.credentials is None else ["--bus.credentials", str(self.plan.credentials)]
        if name == "router":
            return ["--bus.listen", self.endpoint("router"), *secure]
        if self.plan.routed:
            return [
                "--bus.mode",
                "client",
                "--bus.connect",
                self.endpoint("router"),
                "--no-bus.multicast-scouting",
                *secure,
            ]
        args = ["--bus.mode", "peer", "--bus.listen", self.endpoint(name), "--no-bus.multicast-scouting"]
        if earlier:
            args += ["--bus.connect", ",".join(self.endpoint(n) for n in earlier)]
        return args

    def start(self) -> None:
        """Start every process (router first). Raises :class:`CellError` if one exits at once."""
        self.plan.log_dir.mkdir(parents=True, exist_ok=True)
        env = self._env()
        started: list[str] = []
        for name in (["router"] if self.plan.routed else []) + list(self.plan.services):
            port = self.plan.http_ports.get(name) or free_tcp_port()
            urls = self._console_urls() if name == "console" else []
            argv = [sys.executable, "-m", "vlacell.tools.cli", name, "--cell", self.plan.cell, "--http-port", str(port),
                    "--log-level", self.plan.log_level, *self._bus_args(name, started),
                    *([] if name == "router" else ["--clock", self.plan.clock]), *service_args(name, self.plan),
                    *urls, *self.plan.extra_args.get(name, ())]  # fmt: skip
            log_path = self.plan.log_dir / f"{name}.log"
            normal_scheduling()  # the child inherits this thread's policy
            with log_path.open("wb") as sink:
                proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=sink, stderr=subprocess.STDOUT,
                                        env=env, start_new_session=True)  # fmt: skip
            self.launched[name] = Launched(name, argv, proc, log_path, port)
            if name == "router":  # its clients give up at once when nothing listens yet
                self._wait_listening(self.launched[name], self.bus_ports[name])
            else:
                started.append(name)
            log.info("started", extra={"service": name, "pid": proc.pid, "http_port": port})

    @staticmethod
    def _wait_listening(launched: Launched, port: int, timeout_s: float = 30.0) -> None:
        """Wait until ``launched`` accepts TCP connections on ``port`` (loopback). Raises :class:`CellError`
        when it exits first or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            if launched.proc.poll() is not None:
                raise CellError(
                    f"{launched.name} exited with {launched.proc.returncode}:\n{launched.log_tail()}"
                )
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise CellError(
                        f"{launched.name} does not listen on port {port} after {timeout_s:.0f} s:\n"
                        f"{launched.log_tail()}"
                    ) from None
                time.sleep(0.05)

    def _env(self) -> dict[str, str]:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
               PARENT_ENV: str(os.getpid())}  # fmt: skip
        token = self.token_file()
        if token is not None:
            env["VLACELL_HTTP_TOKEN_FILE"] = str(token)
        return env

    def _console_urls(self) -> list[str]:
        """The console's ``--<service>-url`` arguments: the control planes started before it."""
        return [arg for other in SERVICES if other in self.launched
                for arg in (f"--{other}-url", self.launched[other].url)]  # fmt: skip

    def relaunch(self, name: str) -> Launched:
        """Start ``name`` again with the same command line (its log is appended to). Its bus endpoint is the
        same, so the others find it again. Raises ``KeyError`` for a service that was never started."""
        old = self.launched[name]
        env = self._env()
        normal_scheduling()  # the child inherits this thread's policy
        with old.log_path.open("ab") as sink:
            proc = subprocess.Popen(old.argv, stdin=subprocess.DEVNULL, stdout=sink, stderr=subprocess.STDOUT,
                                    env=env, start_new_session=True)  # fmt: skip
        launched = Launched(name, old.argv, proc, old.log_path, old.http_port)
        self.launched[name] = launched
        log.info("restarted", extra={"service": name, "pid": proc.pid})
        return launched

    def failed(self) -> list[Launched]:
        """Services whose process has exited."""
        return [s for s in self.launched.values() if s.proc.poll() is not None]

    def wait_ready(self, timeout_s: float = 120.0, poll_s: float = 0.25) -> None:
        """Wait until every service answers ``/readyz`` with 200.

        Raises :class:`CellError` naming the service, its reasons and its log tail when a process exits or
        ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        pending = dict(self.launched)
        reasons: dict[str, str] = {}
        while pending:
            for name, launched in list(pending.items()):
                if launched.proc.poll() is not None:
                    raise CellError(f"{name} exited with {launched.proc.returncode}:\n{launched.log_tail()}")
                ready, reasons[name] = probe(f"{launched.url}/readyz")
                if ready:
                    del pending[name]
            if not pending:
                return
            if time.monotonic() > deadline:
                detail = "; ".join(f"{n}: {reasons.get(n, '?')}" for n in pending)
                tails = "\n".join(f"--- {n} ---\n{pending[n].log_tail(15)}" for n in pending)
                raise CellError(f"not ready after {timeout_s:.0f} s: {detail}\n{tails}")
            time.sleep(poll_s)

    def stop(self, timeout_s: float = 5.0) -> dict[str, int]:
        """SIGINT every process (reverse start order), wait up to ``timeout_s`` in total, SIGKILL stragglers.

        Returns each service's exit status (``-9`` for a killed one)."""
        for launched in reversed(list(self.launched.values())):
            if launched.proc.poll() is None:
                launched.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        codes: dict[str, int] = {}
        for name, launched in self.launched.items():
            try:
                codes[name] = launched.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("killing a service that did not stop in time", extra={"service": name})
                launched.proc.kill()
                codes[name] = launched.proc.wait()
        return codes


def probe(url: str, timeout_s: float = 1.0) -> tuple[bool, str]:
    """GET ``url``: (answered 200, a short reason: the failing checks, or why it is unreachable). Never raises
    for network errors."""
    result = http_get(url, timeout_s)
    if result.status is None:
        return False, f"unreachable ({result.error})"
    if result.status == 200:
        return True, "ready"
    failing = [
        f"{c.get('name')}: {c.get('detail')}" for c in result.body.get("checks", []) if not c.get("ok")
    ]
    return False, "; ".join(failing) or f"HTTP {result.status}"
