"""A misbehaving node, as its own process: floods a cell's robot with 200,000-step action chunks (7 MB each,
refused as they are decoded) and teleop twists, as fast as it can, until SIGTERM; then prints how many chunks it
sent.

``python -m tests.services.robot.flood ENDPOINT CELL STAMP_NS`` (the chunk is stamped from ``STAMP_NS``).
"""

from __future__ import annotations

import asyncio
import signal
import sys

import numpy as np

from tests.conftest import connector
from vlacell.contracts.messages import ActionChunk, TwistCommand, encode, encoding_of
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES
from vlacell.contracts.topics import POLICY_ACTIONS, ROBOT_TWIST
from vlacell.core.bus import Bus

STEPS = 200_000


async def flood(endpoint: str, cell: str, stamp_ns: int) -> int:
    bus = Bus(connector(endpoint), cell=cell, service="flood")
    await bus.open()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    chunks = bus.raw_publisher(POLICY_ACTIONS.key(cell))
    twists = bus.publisher(ROBOT_TWIST)
    huge = ActionChunk.model_construct(
        header=twists.header(), observation_stamp_ns=stamp_ns, action_names=REFERENCE_ACTION_NAMES,
        target_stamps_ns=stamp_ns + np.arange(1, STEPS + 1, dtype=np.int64) * 1_000_000,
        actions=np.zeros((STEPS, 7), np.float32))  # fmt: skip
    wire, encoding = encode(huge), encoding_of(ActionChunk)
    assert len(wire) > 7_000_000
    count = 0
    try:
        while not stop.is_set():
            await asyncio.to_thread(chunks.put, wire, encoding)
            for _ in range(20):
                twists.put(TwistCommand(header=twists.header(), linear_mps=(0.01, 0.0, 0.0),
                                        angular_radps=(0.0, 0.0, 0.0)))  # fmt: skip
            count += 1
            await asyncio.sleep(0)
    finally:
        await bus.close()
    return count


def main() -> None:
    endpoint, cell, stamp = sys.argv[1:4]
    sent = asyncio.run(flood(endpoint, cell, int(stamp)))
    sys.stdout.write(f"{sent}\n")


if __name__ == "__main__":
    main()
