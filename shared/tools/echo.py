"""The echo service: answers every ``diag.ping`` with an identical ``diag.pong``.

A real, minimal service on the runtime (bus + HTTP health) used by ``vlacell bus-check`` to measure a link:
run it on one host (``vlacell echo``) and the check on another to test an edge-to-workstation connection.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic_settings import SettingsConfigDict

from shared.bus import Publisher
from shared.messages import Ping
from shared.runtime import Service, ServiceRuntime, run_service
from shared.settings import ServiceSettings, load_settings
from shared.topics import topic


class EchoSettings(ServiceSettings):
    """Settings of the echo service (environment prefix ``VLACELL_ECHO_``)."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_ECHO_")

    http_port: int = 8009


class EchoService(Service):
    """Republishes each ping as a pong carrying the same payload, checksum and send time."""

    name = "echo"

    def __init__(self) -> None:
        self._pongs: Publisher[Ping] | None = None
        self.echoed = 0

    async def start(self, runtime: ServiceRuntime) -> None:
        self._pongs = runtime.bus.publisher(topic("diag.pong"))
        runtime.consume(runtime.bus.subscribe(topic("diag.ping")), self._echo, "echo")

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
        from shared.metrics import Metric

        echoed = Metric("vlacell_echo_replies_total", "counter", "pings answered")
        echoed.add(self.echoed)
        return [echoed]


def main(argv: Sequence[str] | None = None) -> int:
    """``vlacell echo``: serve the echo service until SIGTERM/SIGINT."""
    settings = load_settings(EchoSettings, argv, "vlacell echo")
    return run_service(EchoService(), settings)
