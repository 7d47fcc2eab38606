"""A test peer: a service that relays each ``camera.frames`` FrameSet it consumes as an Observation.

Run as ``python -m tests.shared.core.relay_service [settings...] --delay-ms N``. Consuming with a delay makes it
a slow subscriber. Because it is a real service on the runtime, tests can read its ``/metrics`` (rejected,
dropped counters) from outside the process. Test code only: nothing in the product registers it.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Sequence

import numpy as np
from pydantic_settings import SettingsConfigDict

from vlacell.contracts.messages import FrameSet, Observation
from vlacell.contracts.topics import topic
from vlacell.core.bridge import QueueClosed
from vlacell.core.bus import Publisher, Subscription
from vlacell.core.http import run_service
from vlacell.core.runtime import Service, ServiceRuntime
from vlacell.core.settings import ServiceSettings, load_settings


class RelaySettings(ServiceSettings):
    model_config = SettingsConfigDict(env_prefix="VLACELL_TESTRELAY_")

    delay_ms: int = 0


class RelayService(Service):
    name = "relay"

    def __init__(self, delay_ms: int) -> None:
        self._delay_s = delay_ms / 1000
        self._frames: Subscription[FrameSet] | None = None
        self._out: Publisher[Observation] | None = None

    async def start(self, runtime: ServiceRuntime) -> None:
        self._frames = runtime.bus.subscribe(topic("camera.frames"))
        self._out = runtime.bus.publisher(topic("policy.observations"))
        runtime.spawn(self._relay(), "relay")

    async def _relay(self) -> None:
        assert self._frames is not None and self._out is not None
        while True:
            try:
                frames = await self._frames.next_message()
            except QueueClosed:
                return
            if self._delay_s:
                await asyncio.sleep(self._delay_s)
            self._out.put(
                Observation(
                    header=self._out.header(stamp_ns=frames.header.stamp_ns),
                    frames=frames,
                    state_names=(),
                    state=np.zeros(0, np.float32),
                )
            )


def main(argv: Sequence[str]) -> int:
    settings = load_settings(RelaySettings, argv, "relay")
    return run_service(RelayService(settings.delay_ms), settings)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
