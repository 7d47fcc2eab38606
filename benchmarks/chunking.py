"""Asynchronous chunking vs the reference's synchronous stall, through the whole cell on the twin.

The cell (robot twin, camera service, policy service with the scripted expert) runs as separate processes on
an embedded Zenoh network (``tools/vlacell/tools/launch.py``). One pick-and-place episode per run; the only difference
between the two modes is the robot's ``chunk_request_threshold``:

- ``async``: 0.5, the robot asks for the next chunk while half of the current one is still queued;
- ``sync``: 0.0, the robot asks only when its queue ran dry and holds until the chunk arrives (the reference
  system's behaviour: observe -> infer -> execute the whole chunk -> observe ...).

Same policy in both: the scripted expert with 30-step chunks (1 s at 30 Hz) and ``added_latency_ms`` extra per
inference (rehearsing a slower model). Measured per run, from every ``robot.state`` message (125 Hz):

- effective action rate: distinct chunk steps applied per second while the policy is in control (30/s ideal);
- starved share: control ticks in chunk mode with no action step due (the arm ramps down);
- observation-to-first-action latency: for each chunk, the first tick that applies one of its steps minus the
  stamp of the frame set it was computed from (both on the twin's clock): camera capture -> camera service ->
  policy -> robot, p50 / p99;
- episode time: episode start to the cube in the box.

Run from the repository root::

    .venv/bin/python benchmarks/chunking.py                 # 3 runs per mode per latency (0, 250 ms)
    .venv/bin/python benchmarks/chunking.py --runs 1 --latency-ms 250
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vlacell.contracts.messages import ControlMode, EpisodeEvent, EpisodeEventKind, RobotState
from vlacell.contracts.topics import Delivery, topic
from vlacell.core.bus import Bus
from vlacell.tools.launch import Cell, CellPlan

TASK = "Pick up the green cube and put it in the blue box."
MODES = {"async": "0.5", "sync": "0.0"}


def metric(url: str, name: str) -> float:
    text = urllib.request.urlopen(f"{url}/metrics", timeout=5).read().decode()
    for line in text.splitlines():
        if line.startswith((name + "{", name + " ")):
            return float(line.rsplit(" ", 1)[1])
    raise KeyError(name)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


async def one_episode(cell: Cell, timeout_s: float, service: str = "bench") -> dict[str, Any]:
    """One episode started on the bus as ``service`` (on the secure cell an identity that may start episodes
    and watch the cell: ``recorder``)."""
    bus = Bus(cell.bus_settings(), cell=cell.plan.cell, service=service)
    await bus.open()
    try:
        states = bus.subscribe(topic("robot.state"), depth=100_000, delivery=Delivery.LOSSLESS)
        task = bus.subscribe(topic("sim.task"))
        await bus.wait_for_service("policy", timeout_s=30)
        await asyncio.sleep(1.5)  # every subscription has propagated
        while states.get_nowait() is not None:
            pass
        events = bus.publisher(topic("episode.events"))
        events.put(EpisodeEvent(header=events.header(), episode_id="bench", kind=EpisodeEventKind.STARTED,
                                task=TASK))  # fmt: skip
        start, done = time.monotonic(), False
        received: list[RobotState] = []
        while time.monotonic() - start < timeout_s and not done:
            status = (await asyncio.wait_for(task.get(), 10)).message
            done = bool(status.in_box.get("green"))
            while (item := states.get_nowait()) is not None:
                received.append(item.message)
        elapsed = time.monotonic() - start
        events.put(EpisodeEvent(header=events.header(), episode_id="bench", kind=EpisodeEventKind.STOPPED))
    finally:
        await bus.close()
    chunk = [s for s in received if s.mode is ControlMode.CHUNK]
    first_seen: dict[int, int] = {}
    for state in chunk:
        obs = state.applied_observation_stamp_ns
        if obs is not None and obs not in first_seen:
            first_seen[obs] = state.header.stamp_ns
    latencies = [(t - obs) / 1e6 for obs, t in first_seen.items()]
    starved = sum(1 for s in chunk if s.applied_observation_stamp_ns is None)
    chunk_s = (chunk[-1].header.stamp_ns - chunk[0].header.stamp_ns) / 1e9 if len(chunk) > 1 else 0.0
    url = cell.launched["robot"].url
    steps = metric(url, "vlacell_robot_steps_applied_total")
    return {
        "success": done,
        "episode_s": elapsed,
        "chunks": len(first_seen),
        "starved_share": starved / max(1, len(chunk)),
        "action_rate_hz": steps / chunk_s if chunk_s else 0.0,
        "obs_to_action_ms": latencies,
    }


def run_mode(mode: str, latency_ms: float, timeout_s: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="vlacell-bench-") as tmp:
        extra = {
            "policy": (
                "--added-latency-ms",
                str(latency_ms),
                "--runner",
                '{"type": "scripted", "chunk_size": 30}',
            ),
            "robot": ("--chunk-request-threshold", MODES[mode]),
        }
        plan = CellPlan(cell=f"bench{os.getpid()}", services=("robot", "camera", "policy"), http_ports={},
                        log_dir=Path(tmp), extra_args=extra, log_level="WARNING")  # fmt: skip
        cell = Cell(plan)
        cell.start()
        try:
            cell.wait_ready(120)
            return asyncio.run(one_episode(cell, timeout_s))
        finally:
            cell.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 250.0])
    parser.add_argument("--timeout-s", type=float, default=60.0)
    args = parser.parse_args()
    print(f"# {' '.join(shlex.quote(a) for a in sys.argv)}")
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    )
    for latency in args.latency_ms:
        results: dict[str, list[dict[str, Any]]] = {m: [] for m in MODES}
        for _ in range(args.runs):
            for mode in MODES:  # interleaved, so drift in machine load hits both modes alike
                results[mode].append(run_mode(mode, latency, args.timeout_s))
        print(
            f"\n## added policy latency {latency:.0f} ms, 30-step chunks, {args.runs} runs per mode (medians)"
        )
        print(
            "| mode | success | episode s | action rate /s | starved | obs->action p50 ms | p99 ms | chunks |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for mode, runs in results.items():
            lat = [v for r in runs for v in r["obs_to_action_ms"]]
            med = {k: statistics.median(r[k] for r in runs) for k in ("episode_s", "action_rate_hz", "starved_share",
                                                                       "chunks")}  # fmt: skip
            print(f"| {mode} | {sum(r['success'] for r in runs)}/{len(runs)} | {med['episode_s']:.1f} | "
                  f"{med['action_rate_hz']:.1f} | {med['starved_share']:.1%} | {percentile(lat, 0.5):.0f} | "
                  f"{percentile(lat, 0.99):.0f} | {med['chunks']:.0f} |")  # fmt: skip
        a, s = results["async"], results["sync"]
        ratio = statistics.median(r["action_rate_hz"] for r in a) / statistics.median(
            r["action_rate_hz"] for r in s
        )
        faster = statistics.median(r["episode_s"] for r in s) / statistics.median(r["episode_s"] for r in a)
        print(f"\nasync / sync: action rate x{ratio:.2f}, episode time sync / async x{faster:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
