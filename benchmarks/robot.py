"""The robot service end to end on the twin: real-time factor and control-loop period jitter.

Unlike ``benchmarks/twin.py`` (the simulator alone) this runs the whole service in-process: the control thread
with the safety layer and executor, ``robot.state`` published every tick, the three camera device streams
rendered and published at 30 Hz of simulated time, ``sim.scene`` / ``sim.task`` at 10 Hz, all on a real Zenoh
session (listening on loopback; nobody subscribes). The arm follows a circular teleop twist (0.05 m/s).

- real-time factor: ``realtime=False`` (simulated time runs as fast as the CPU allows); simulated seconds per
  wall second, per camera size.
- jitter: ``realtime=True`` (paced to wall time, 125 Hz control, 500 Hz physics, cameras at 256x256); the
  wall-clock period between consecutive ticks: p50 / p99 / max, and the deviation from the 8 ms period.

Run from the repository root::

    .venv/bin/python benchmarks/robot.py            # 3 runs of 5 s per setting
    .venv/bin/python benchmarks/robot.py --quick    # 1 run of 2 s
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import shlex
import statistics
import sys
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from vlacell.core.runtime import ServiceRuntime
from vlacell.core.settings import BusSettings
from vlacell.robot.control import Tick
from vlacell.robot.service import RobotService
from vlacell.robot.settings import RobotSettings
from vlacell.tools.buscheck import free_tcp_port


def settings(size: tuple[int, int], realtime: bool, cameras_on: bool = True) -> RobotSettings:
    cameras = dict.fromkeys(("top", "side", "wrist"), size)
    return RobotSettings(
        cell="bench",
        realtime=realtime,
        publish_cameras=cameras_on,
        bus=BusSettings(listen=(f"tcp/127.0.0.1:{free_tcp_port()}",), multicast_scouting=False),
        backend={"type": "mujoco", "model": {"camera_sizes": cameras}},
    )


async def run_once(
    size: tuple[int, int], realtime: bool, seconds: float, cameras_on: bool = True
) -> dict[str, Any]:
    service = RobotService(settings(size, realtime, cameras_on))
    runtime = ServiceRuntime(service, service.settings)
    tick_wall_ns: list[int] = []
    tick_sim_ns: list[int] = []
    publish = service._on_tick

    def on_tick(tick: Tick) -> None:
        tick_wall_ns.append(time.monotonic_ns())
        tick_sim_ns.append(tick.state.stamp_ns)
        publish(tick)

    service._on_tick = on_tick  # type: ignore[method-assign]
    await runtime.start()
    try:
        assert service.loop is not None
        box = service.loop.mailbox
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            phase = (time.monotonic() - start) * 2.0
            with box.lock:
                box.twist = (
                    np.array([0.05 * np.cos(phase), 0.05 * np.sin(phase), 0.0]),
                    np.zeros(3),
                    None,
                    100,
                )
            await asyncio.sleep(0.02)
    finally:
        await runtime.stop()
    skip = len(tick_wall_ns) // 10  # warm-up
    wall = np.array(tick_wall_ns[skip:], dtype=np.int64)
    sim = np.array(tick_sim_ns[skip:], dtype=np.int64)
    periods_ms = np.diff(wall) / 1e6
    return {
        "rtf": float((sim[-1] - sim[0]) / (wall[-1] - wall[0])),
        "ticks": len(wall),
        "frames": service.frames_published,
        "period_p50_ms": float(np.percentile(periods_ms, 50)),
        "period_p99_ms": float(np.percentile(periods_ms, 99)),
        "period_max_ms": float(periods_ms.max()),
        "dev_p99_ms": float(np.percentile(np.abs(periods_ms - service.backend.control_period_s * 1e3), 99)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    runs, seconds = (1, 2.0) if args.quick else (args.runs, args.seconds)
    print("# robot service benchmark\n")
    print(f"- command: `{shlex.join([sys.executable.split('/')[-1], *sys.argv])}`")
    print(f"- machine: {platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores,"
          f" load {os.getloadavg()[0]:.2f}, MUJOCO_GL={os.environ['MUJOCO_GL']}")  # fmt: skip
    print(f"- {runs} runs x {seconds:.0f} s wall each; medians over runs\n")
    print("| setting | real-time factor (runs) | ticks/s | frames published/s |")
    print("|---|---|---:|---:|")
    for size in ((256, 256), (640, 480)):
        results = [asyncio.run(run_once(size, False, seconds)) for _ in range(runs)]
        rtfs = [r["rtf"] for r in results]
        tps = statistics.median(r["ticks"] for r in results) / (seconds * 0.9)
        fps = statistics.median(r["frames"] for r in results) / seconds
        print(f"| unpaced, 3 cameras {size[0]}x{size[1]} | {statistics.median(rtfs):.2f}x "
              f"({', '.join(f'{x:.2f}' for x in rtfs)}) | {tps:.0f} | {fps:.0f} |")  # fmt: skip
    print(
        "\n| setting | period p50 (ms) | p99 (ms) | max (ms) | p99 deviation from 8 ms (ms) | real-time factor |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for label, cameras_on in (("3 cameras 256x256 @ 30 Hz", True), ("no cameras", False)):
        results = [asyncio.run(run_once((256, 256), True, seconds * 2, cameras_on)) for _ in range(runs)]

        def med(key: str, results: list[dict[str, Any]] = results) -> float:
            return float(statistics.median(r[key] for r in results))

        print(f"| paced 125 Hz, {label} | {med('period_p50_ms'):.2f} | {med('period_p99_ms'):.2f} | "
              f"{med('period_max_ms'):.2f} | {med('dev_p99_ms'):.2f} | {med('rtf'):.3f}x |")  # fmt: skip


if __name__ == "__main__":
    main()
