"""A lean receiver process for the replay timing test: records when each sample of one key arrives.

``python -m tests.tools.arrivals ENDPOINT CELL KEY COUNT OUT``: listens on ENDPOINT, writes
``ready`` to OUT.ready once subscribed, then the arrival times (perf_counter seconds, one per line) of COUNT
samples to OUT. Its own process, so the measurement is not disturbed by the test process's heap and threads.
"""

from __future__ import annotations

import asyncio
import gc
import sys
import time
from pathlib import Path

from vlacell.core.bus import Bus
from vlacell.core.settings import BusSettings


async def main(endpoint: str, cell: str, key: str, count: int, out: Path) -> None:
    bus = Bus(BusSettings(listen=(endpoint,), multicast_scouting=False), cell=cell, service="arrivals")
    await bus.open()
    arrivals: list[float] = []
    done = asyncio.Event()
    loop = asyncio.get_running_loop()

    def on_sample(_sample: object) -> None:
        arrivals.append(time.perf_counter())
        if len(arrivals) == count:
            loop.call_soon_threadsafe(done.set)

    bus.subscribe_raw(key, callback=on_sample)
    gc.freeze()
    await asyncio.to_thread(out.with_suffix(".ready").write_text, "ready")
    try:
        await asyncio.wait_for(done.wait(), 60)
    finally:
        await asyncio.to_thread(out.write_text, "\n".join(f"{t:.9f}" for t in arrivals))
        await bus.close()


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), Path(sys.argv[5])))
