"""``vlacell bus-check``: prove the bus works end to end and measure it.

Starts an echo service in a second process (or, with ``--remote``, uses one already running elsewhere),
waits for its liveliness token, then sends typed pings of each payload size one at a time and checks that
every echo comes back intact (CRC32 of the payload, request sequence number). Prints round-trip times
(p50/p99) per size and exits 0 only if every ping returned.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
import zlib
from collections.abc import Sequence

import numpy as np
from pydantic import Field
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.messages import Ping
from vlacell.contracts.topics import DIAG_PING, DIAG_PONG
from vlacell.core.bus import Bus
from vlacell.core.logs import configure_logging
from vlacell.core.settings import BusSettings, ServiceSettings, load_settings

#: 64 B (a command) and 3 x 256x256x3 uint8 + 7 float32 (an observation's size)
DEFAULT_SIZES = (64, 3 * 256 * 256 * 3 + 7 * 4)


class BusCheckSettings(ServiceSettings):
    """Settings of ``vlacell bus-check`` (environment prefix ``VLACELL_BUSCHECK_``)."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_BUSCHECK_")

    count: int = Field(default=200, gt=0, le=100_000, description="pings per payload size")
    sizes: tuple[int, ...] = Field(default=DEFAULT_SIZES, description="payload sizes in bytes")
    remote: bool = Field(default=False, description="use an echo service already on the bus")
    timeout_s: float = Field(default=5.0, gt=0, description="per-ping and start-up timeout")
    bus: BusSettings = BusSettings(multicast_scouting=False)
    log_level: str = "WARNING"


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _spawn_echo(settings: BusCheckSettings, endpoint: str) -> subprocess.Popen[bytes]:
    argv = [
        sys.executable, "-m", "vlacell.tools.cli", "echo",
        "--cell", settings.cell,
        "--bus.connect", endpoint,
        "--no-bus.multicast-scouting",
        "--http-port", "0",
        "--log-level", "WARNING",
    ]  # fmt: skip
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})


async def _measure(bus: Bus, settings: BusCheckSettings) -> bool:
    pings = bus.publisher(DIAG_PING)
    pongs = bus.subscribe(DIAG_PONG)
    await bus.wait_for_service("echo", timeout_s=settings.timeout_s * 3)
    rng = np.random.default_rng(0)
    all_ok = True
    _out(f"{'payload':>12}  {'sent':>6}  {'intact':>6}  {'rtt p50':>10}  {'rtt p99':>10}")
    for size in settings.sizes:
        payload = rng.integers(0, 256, size, dtype=np.uint8)
        checksum = zlib.crc32(payload)
        rtts: list[int] = []
        intact = 0
        # The first pings also wait for the echo's subscription to be routed; retry until one comes back.
        warm_deadline = time.monotonic() + settings.timeout_s * 3
        for i in range(settings.count + 5):
            header = pings.header()
            pings.put(
                Ping(header=header, sent_monotonic_ns=time.monotonic_ns(), payload=payload, checksum=checksum)
            )
            timeout = settings.timeout_s if i else max(0.05, warm_deadline - time.monotonic())
            try:
                while True:
                    pong = await asyncio.wait_for(pongs.next_message(), timeout)
                    if pong.echo_of_seq == header.seq:
                        break
            except TimeoutError:
                if i == 0 and time.monotonic() < warm_deadline:
                    continue
                _out(f"ping {header.seq} ({size} B) got no echo within {timeout:.1f} s")
                all_ok = False
                break
            if i < 5:
                continue  # warm-up
            rtts.append(time.monotonic_ns() - pong.sent_monotonic_ns)
            intact += int(zlib.crc32(pong.payload) == checksum and pong.payload.shape == payload.shape)
        ok = intact == settings.count
        all_ok &= ok
        p50, p99 = (np.percentile(rtts, [50, 99]) / 1e3) if rtts else (float("nan"), float("nan"))
        _out(f"{size:>10} B  {settings.count:>6}  {intact:>6}  {p50:>7.0f} us  {p99:>7.0f} us")
    return all_ok


async def _run(settings: BusCheckSettings) -> int:
    child: subprocess.Popen[bytes] | None = None
    bus_settings = settings.bus
    if not settings.remote:
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        bus_settings = bus_settings.model_copy(update={"listen": (endpoint,)})
    bus = Bus(bus_settings, cell=settings.cell, service="bus-check", instance=settings.instance)
    await bus.open()
    try:
        if not settings.remote:
            child = _spawn_echo(settings, bus_settings.listen[0])
            _out(f"echo service started in process {child.pid}, linked over {bus_settings.listen[0]}")
        ok = await _measure(bus, settings)
    finally:
        if child is not None:
            child.send_signal(signal.SIGTERM)
            try:
                code = await asyncio.to_thread(child.wait, 5)
                _out(f"echo service stopped (exit {code})")
            except subprocess.TimeoutExpired:
                child.kill()
                _out("echo service did not stop within 5 s and was killed")
                ok = False
        await bus.close()
    _out("bus check " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the check; returns the exit status."""
    settings = load_settings(BusCheckSettings, argv, "vlacell bus-check")
    configure_logging(settings.log_level, settings.log_format, service="bus-check", cell=settings.cell)
    return asyncio.run(_run(settings))
