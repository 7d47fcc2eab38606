"""The console's logic: what the cell is doing (from the bus and the services' ``/readyz``), the operator's
controls relayed to the services that own them, and teleoperation with its deadman.

Collaborators come in as arguments: the settings, an ``httpx.AsyncClient`` for the other control planes (a test
hands one with a mock transport) and the runtime's bus and clock. Everything runs on the event loop.

- Watches: ``robot.state`` (latest), ``robot.info`` (the action mapping: what full deflection means),
  ``episode.events`` (the running episode and its task).
- Publishes: ``robot.twist`` (teleop, only while the robot gives teleop the arm) and ``robot.estop``.
- Relays over HTTP: the recorder's episode API, the camera service's MJPEG streams, the robot's e-stop reset
  and authority switch; it asks every service's ``/readyz`` every ``services_poll_s``.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import httpx
from pydantic import ValidationError

from vlacell.console.settings import ConsoleSettings
from vlacell.console.teleop import STOP_TIMEOUT_MS, Deadman, PadFrame, Scales, TeleopTwist
from vlacell.contracts.messages import (
    ControlAuthority,
    EpisodeEvent,
    EpisodeEventKind,
    EstopCommand,
    RobotInfo,
    RobotState,
    TwistCommand,
)
from vlacell.contracts.ports import SERVICES
from vlacell.contracts.reference import ActionMapping
from vlacell.contracts.topics import EPISODE_EVENTS, ROBOT_ESTOP, ROBOT_INFO, ROBOT_STATE, ROBOT_TWIST
from vlacell.core.bus import Publisher
from vlacell.core.logs import RateLimitedLog
from vlacell.core.metrics import Metric
from vlacell.core.runtime import Service, ServiceRuntime

log = logging.getLogger(__name__)


class TeleopBusy(RuntimeError):
    """Another page already drives the arm (one teleop link at a time)."""


@dataclass
class Episode:
    """The episode running now, as the episode events told it."""

    episode_id: str
    task: str
    started_ns: int


@dataclass
class ServiceHealth:
    """The last answer of one service's ``/readyz``."""

    ready: bool
    detail: str


def _summary(body: Any) -> str:
    """The failing checks of a ``/readyz`` body, in one line."""
    if not isinstance(body, dict):
        return ""
    failing = [f"{c.get('name')}: {c.get('detail')}" for c in body.get("checks", []) if not c.get("ok")]
    return "; ".join(failing) or "ready"


class ConsoleService(Service):
    """See the module docstring."""

    name = "console"
    protected_reads = (r"/api/episodes/[^/]+/mcap",)

    def __init__(self, settings: ConsoleSettings, http: httpx.AsyncClient | None = None) -> None:
        self.settings = settings
        self.http = http
        self.robot: RobotState | None = None
        self.robot_info: RobotInfo | None = None
        self.episode: Episode | None = None
        self.services: dict[str, ServiceHealth] = {}
        self.teleop: Deadman | None = None
        self.teleop_source = ""
        self.frames_received = 0
        self.frames_rejected = 0
        self.frames_ignored = 0  # frames while the policy has the arm
        self.twists_sent = 0
        self.estops_sent = 0
        self._reject_log = RateLimitedLog(log)
        self._twist: Publisher[TwistCommand] | None = None
        self._estop: Publisher[EstopCommand] | None = None
        self._runtime: ServiceRuntime | None = None
        self._own_http = False

    async def start(self, runtime: ServiceRuntime) -> None:
        self._runtime = runtime
        logging.getLogger("httpx").setLevel(logging.WARNING)  # not a line per /readyz poll
        if self.http is None:
            token = self.settings.token()  # the cell's token: the other control planes need it too
            headers = {"authorization": f"Bearer {token}"} if token else {}
            self.http = httpx.AsyncClient(timeout=self.settings.http_timeout_s, headers=headers)
            self._own_http = True
        bus = runtime.bus
        self._twist = bus.publisher(ROBOT_TWIST)
        self._estop = bus.publisher(ROBOT_ESTOP)
        runtime.consume(bus.subscribe(ROBOT_STATE), self._on_state, "consume-robot.state")
        runtime.consume(bus.subscribe(ROBOT_INFO), self._on_info, "consume-robot.info")
        runtime.consume(bus.subscribe(EPISODE_EVENTS), self._on_episode, "consume-episode.events")
        runtime.spawn(self._poll_services(), "poll-services")

    async def stop(self) -> None:
        if self.teleop is not None:
            self._send(self.teleop.release())
        if self._own_http and self.http is not None:
            await self.http.aclose()

    # -- watching ---------------------------------------------------------------------------------------

    def _on_state(self, state: RobotState) -> None:
        self.robot = state

    def _on_info(self, info: RobotInfo) -> None:
        self.robot_info = info

    def _on_episode(self, event: EpisodeEvent) -> None:
        if event.kind is EpisodeEventKind.STARTED:
            self.episode = Episode(event.episode_id, event.task, event.header.stamp_ns)
        elif self.episode is not None and self.episode.episode_id == event.episode_id:
            self.episode = None

    async def _poll_services(self) -> None:
        while True:
            results = await asyncio.gather(*(self.readiness(name) for name in SERVICES))
            self.services = dict(zip(SERVICES, results, strict=True))
            await asyncio.sleep(self.settings.services_poll_s)

    async def readiness(self, service: str) -> ServiceHealth:
        """One service's ``/readyz`` now (unreachable = not ready, with the reason)."""
        assert self.http is not None
        try:
            response = await self.http.get(f"{self.settings.url(service)}/readyz", timeout=1.0)
        except httpx.HTTPError as exc:
            return ServiceHealth(False, f"unreachable: {type(exc).__name__}")
        try:
            body = response.json()
        except ValueError:
            body = None
        return ServiceHealth(response.status_code == 200, _summary(body) or f"HTTP {response.status_code}")

    def scales(self) -> tuple[Scales, bool]:
        """What full deflection means on this robot, and whether the robot announced it (else the reference's
        mapping is assumed)."""
        announced = self.robot_info is not None
        mapping = self.robot_info.action_mapping if self.robot_info is not None else ActionMapping()
        return Scales(mapping.linear_scale_mps, mapping.angular_scale_radps, mapping.gripper_open_m,
                      mapping.gripper_closed_m, self.settings.speed_fraction), announced  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        """What the page shows, as JSON-ready data."""
        robot: dict[str, Any] | None = None
        now_ns = self.robot.header.stamp_ns if self.robot is not None else None
        if self.robot is not None:
            r = self.robot
            robot = {
                "stamp_ns": r.header.stamp_ns,
                "tcp_position_m": r.tcp_position_m,
                "tcp_orientation_xyzw": r.tcp_orientation_xyzw,
                "tcp_speed_mps": sum(v * v for v in r.tcp_linear_mps) ** 0.5,
                "gripper_position_m": r.gripper_position_m,
                "mode": r.mode.value,
                "authority": r.authority.value,
                "estop_latched": r.estop_latched,
                "protective_stop": r.protective_stop,
                "safety_reasons": list(r.safety_reasons),
                "applied_linear_mps": r.applied_linear_mps,
                "applied_angular_radps": r.applied_angular_radps,
            }
        episode = None
        if self.episode is not None:
            elapsed = (now_ns - self.episode.started_ns) / 1e9 if now_ns is not None else 0.0
            episode = {
                "id": self.episode.episode_id,
                "task": self.episode.task,
                "elapsed_s": max(0.0, elapsed),
            }
        scales, announced = self.scales()
        return {
            "cell": self.settings.cell,
            "robot": robot,
            "episode": episode,
            "services": {n: {"ready": h.ready, "detail": h.detail} for n, h in self.services.items()},
            "teleop": {
                "connected": self.teleop is not None,
                "source": self.teleop_source,
                "moving": bool(self.teleop and self.teleop.moving),
                "stops": self.teleop.stops if self.teleop is not None else 0,
                "frames_rejected": self.frames_rejected,
                "rate_hz": self.settings.teleop_rate_hz,
                "max_linear_mps": scales.linear_mps * scales.speed_fraction,
                "max_angular_radps": scales.angular_radps * scales.speed_fraction,
                "mapping_announced": announced,
            },
        }

    # -- controls ---------------------------------------------------------------------------------------

    def estop(self, reason: str) -> None:
        """Latch the robot's e-stop over the bus (the robot acts on it ahead of everything queued)."""
        assert self._estop is not None
        self._estop.put(EstopCommand(header=self._estop.header(), reason=reason))
        self.estops_sent += 1
        log.warning("e-stop sent from the console", extra={"reason": reason})

    async def forward(self, service: str, method: str, path: str, body: Any = None) -> httpx.Response:
        """``method path`` on ``service``'s control plane. Raises ``httpx.HTTPError`` when it cannot be reached."""
        assert self.http is not None
        return await self.http.request(method, f"{self.settings.url(service)}{path}", json=body)

    # -- teleoperation ----------------------------------------------------------------------------------

    def _teleop_allowed(self) -> bool:
        return self.robot is not None and self.robot.authority is ControlAuthority.TELEOP

    def _send(self, twist: TeleopTwist) -> None:
        if self._twist is None or not self._teleop_allowed():
            return
        pub = self._twist
        pub.put(TwistCommand(header=pub.header(), linear_mps=twist.linear_mps, angular_radps=twist.angular_radps,
                             gripper_position_m=twist.gripper_position_m,
                             timeout_ms=STOP_TIMEOUT_MS if twist.stop else self.settings.twist_timeout_ms))  # fmt: skip
        self.twists_sent += 1

    async def teleop_link(
        self,
        receive: Callable[[], Awaitable[str]],
        send: Callable[[dict[str, Any]], Awaitable[None]],
        source: str,
    ) -> None:
        """Serve one operator link until ``receive`` raises (the socket closed), then stop the arm.

        Messages: ``{"type": "pad", ...}`` (:class:`PadFrame`) and ``{"type": "release"}`` (the page lost focus
        or the operator let go). A malformed one is answered ``{"type": "error", "detail": ...}``, counted and
        logged; the link goes on. Raises :class:`TeleopBusy` if another link is open."""
        if self.teleop is not None:
            raise TeleopBusy(f"teleop is in use from {self.teleop_source}")
        assert self._runtime is not None
        clock = self._runtime.clock
        deadman = Deadman(self.settings.deadman_ms * 1_000_000)
        self.teleop, self.teleop_source = deadman, source
        log.info("teleop link opened", extra={"peer": source})

        async def watch() -> None:
            period = min(self.settings.deadman_ms / 4000, 0.5 / self.settings.teleop_rate_hz)
            while True:
                await asyncio.sleep(period)
                if (stop := deadman.check(clock.monotonic_ns())) is not None:
                    log.info("teleop went quiet: arm stopped", extra={"peer": source})
                    self._send(stop)

        watcher = asyncio.get_running_loop().create_task(watch())
        ignored = 0  # this link's frames refused because the policy has the arm
        try:
            while True:
                text = await receive()
                try:
                    data = json.loads(text)
                    kind = data.get("type") if isinstance(data, dict) else None
                    if kind == "release":
                        self._send(deadman.release())
                        continue
                    frame = PadFrame.model_validate(data)
                except (ValueError, ValidationError) as exc:
                    self.frames_rejected += 1
                    detail = (
                        str(exc).splitlines()[0][:300]
                        if not isinstance(exc, ValidationError)
                        else (
                            "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())[
                                :300
                            ]
                        )
                    )
                    self._reject_log.warning("frame", "teleop frame rejected", detail=detail, peer=source)
                    await send({"type": "error", "detail": f"frame rejected: {detail}"})
                    continue
                self.frames_received += 1
                twist = deadman.frame(frame, clock.monotonic_ns(), self.scales()[0])
                if twist is None:
                    continue
                if not self._teleop_allowed():
                    self.frames_ignored += 1
                    ignored += 1
                    if (
                        ignored % round(self.settings.teleop_rate_hz) == 0
                    ):  # after a second of them, once a second
                        await send({"type": "error", "detail": "the policy has the arm: take control first"})
                    continue
                ignored = 0
                self._send(twist)
        finally:
            watcher.cancel()
            self._send(deadman.release())
            self.teleop = None
            log.info("teleop link closed: arm stopped", extra={"peer": source})

    def metrics(self) -> list[Metric]:
        frames = Metric("vlacell_console_teleop_frames_total", "counter", "teleop frames, by outcome")
        frames.add(self.frames_received, outcome="accepted")
        frames.add(self.frames_rejected, outcome="rejected")
        frames.add(self.frames_ignored, outcome="ignored_policy_has_arm")
        twists = Metric("vlacell_console_twists_total", "counter", "twist commands published")
        twists.add(self.twists_sent)
        estops = Metric("vlacell_console_estops_total", "counter", "e-stops sent from the page")
        estops.add(self.estops_sent)
        return [frames, twists, estops]
