"""The echo service: answers every ``diag.ping`` with an identical ``diag.pong``.

A real, minimal service on the runtime (bus + HTTP health) used by ``vlacell bus-check`` to measure a link:
run it on one host (``vlacell echo``) and the check on another to test an edge-to-workstation connection.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic_settings import SettingsConfigDict

from vlacell.contracts.messages import Ping
from vlacell.contracts.ports import HTTP_PORTS
from vlacell.contracts.topics import DIAG_PING, DIAG_PONG
from vlacell.core.bus import Publisher
from vlacell.core.http import run_service
from vlacell.core.runtime import Service, ServiceRuntime
from vlacell.core.settings import ServiceSettings, load_settings


class EchoSettings(ServiceSettings):
    """Settings of the echo service (environment prefix ``VLACELL_ECHO_``)."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_ECHO_")

    http_port: int = HTTP_PORTS["echo"]


class EchoService(Service):
    """Republishes each ping as a pong carrying the same payload, checksum and send time."""

    name = "echo"

    def __init__(self) -> None:
        self._pongs: Publisher[Ping] | None = None
        self.echoed = 0

    async def start(self, runtime: ServiceRuntime) -> None:
        self._pongs = runtime.bus.publisher(DIAG_PONG)
        runtime.consume(runtime.bus.subscribe(DIAG_PING), self._echo, "echo")

    def _echo(self, ping: Ping) -> None:
        assert self._pongs is not None
        self._pongs.put(
            Ping(
                header=self._pongs.header(stamp_ns=ping.header.stamp_ns),
                sent_monotonic_ns=ping.sent_monotonic_ns,
                payload=ping.payload,
                checksum=ping.checksum,
                echo_of_seq=ping.header.seq,
            )
        )
        self.echoed += 1

    def metrics(self) -> list[Any]:
        from vlacell.core.metrics import Metric

        echoed = Metric("vlacell_echo_replies_total", "counter", "pings answered")
        echoed.add(self.echoed)
        return [echoed]


def main(argv: Sequence[str] | None = None) -> int:
    """``vlacell echo``: serve the echo service until SIGTERM/SIGINT."""
    settings = load_settings(EchoSettings, argv, "vlacell echo")
    return run_service(EchoService(), settings)
