"""The camera service under the reference load: can it sustain 3 x 30 fps on 2 cores with CPU to spare?

Three synthetic 1280x720 cameras at 30 fps, each through the reference top camera's full pipeline (turn
clockwise, crop the bottom 720x720 square of the turned image) and JPEG at quality 90, assembled into frame
sets at 30 Hz and published on a real Zenoh session (listening on loopback). The whole service runs in this
process (capture threads, publisher task, bus); the process is pinned to 2 CPUs with
``os.sched_setaffinity`` before the service starts (every thread inherits it, threads that already exist are
pinned too). A subscriber in a second process (pinned to other CPUs where the host has them) receives the
frame sets, so the publish path is the real one.

Measured per run, over ``--seconds`` after ``--warmup-s``:

- fps per camera: frames the capture thread processed per second, and distinct frames published per second;
- CPU: each capture thread's CPU time (``pthread_getcpuclockid``) / wall, and the whole process's
  (``time.process_time``) / wall in cores (publisher task, Zenoh threads and OpenCV's pool included). The
  capture threads' share includes drawing the synthetic pattern (measured separately and reported: a real
  camera's driver / decode cost takes its place);
- latency: capture to publish, per frame at its first publication (publish time minus ``capture_ns``), p50 /
  p99 per camera; and capture to receive in the subscriber process;
- frame sets per second and the share that was complete.

Each figure is the median over ``--runs`` runs (fresh service each). Run from the repository root::

    .venv/bin/python benchmarks/camera.py            # 3 runs of 20 s (+2 s warm-up), ~75 s
    .venv/bin/python benchmarks/camera.py --quick    # 1 run of 5 s
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np

from vlacell.camera.service import CameraService
from vlacell.camera.settings import CameraSettings
from vlacell.camera.sources.base import SourceContext
from vlacell.camera.sources.synthetic import SyntheticConfig, SyntheticSource
from vlacell.contracts.messages import FrameSet
from vlacell.contracts.topics import topic
from vlacell.core.bus import Bus
from vlacell.core.runtime import ServiceRuntime
from vlacell.core.settings import BusSettings
from vlacell.tools.buscheck import free_tcp_port

NAMES = ("top", "side", "wrist")
SIZE = (1280, 720)
FPS = 30.0


def cameras() -> list[dict[str, Any]]:
    """Three copies of the reference top camera on synthetic 1280x720 sources (different patterns)."""
    return [
        {
            "name": name,
            "source": {"type": "synthetic", "width_px": SIZE[0], "height_px": SIZE[1], "fps": FPS,
                       "pattern": "bars" if i % 2 == 0 else "gradient"},
            "pipeline": {"rotation": "cw90", "crop": {"rows": [560, 1280], "cols": [0, 720]}},
            "encoding": "jpeg",
            "jpeg_quality": 90,
        }
        for i, name in enumerate(NAMES)
    ]  # fmt: skip


def pin(cpus: set[int]) -> None:
    """Pin this process and every thread it already has to ``cpus`` (new threads inherit it)."""
    os.sched_setaffinity(0, cpus)
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:  # the thread ended meanwhile
            continue


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


class BenchService(CameraService):
    """Records every frame's first publication: (camera, capture-to-publish ns)."""

    def __init__(self, settings: CameraSettings) -> None:
        super().__init__(settings)
        self.first: dict[str, dict[int, int]] = {name: {} for name in NAMES}
        self.recording = False

    def publish_once(self) -> FrameSet:
        message = super().publish_once()
        if self.recording:
            now = time.time_ns()
            for frame in message.frames:
                self.first[frame.camera].setdefault(frame.header.seq, now - frame.header.stamp_ns)
        return message


async def subscriber(endpoint: str, seconds: float, warmup_s: float) -> dict[str, Any]:
    """Subscriber-process side: receive frame sets for ``warmup_s + seconds``; stats over the last part."""
    bus = Bus(BusSettings(connect=(endpoint,), multicast_scouting=False), cell="bench", service="bench-sub")
    await bus.open()
    sub = bus.subscribe(topic("camera.frames"), depth=8)
    latencies: list[float] = []
    seen: set[tuple[str, int]] = set()
    sets = 0
    start = None
    while True:
        try:
            received = await asyncio.wait_for(sub.get(), 10)
        except TimeoutError:
            break
        now = time.time_ns()
        start = start or time.monotonic()
        elapsed = time.monotonic() - start
        if elapsed > warmup_s + seconds:
            break
        if elapsed < warmup_s:
            continue
        sets += 1
        for frame in received.message.frames:
            if (frame.camera, frame.header.seq) not in seen:
                seen.add((frame.camera, frame.header.seq))
                latencies.append((now - frame.header.stamp_ns) / 1e6)
    await bus.close()
    return {"sets_per_s": sets / seconds, "p50_ms": pct(latencies, 50), "p99_ms": pct(latencies, 99)}


async def run_once(seconds: float, warmup_s: float, cpus: set[int], others: set[int]) -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    settings = CameraSettings(
        cell="bench",
        bus=BusSettings(listen=(endpoint,), multicast_scouting=False),
        http_port=0,
        cameras=cameras(),
        output_rate_hz=30.0,
    )
    service = BenchService(settings)
    runtime = ServiceRuntime(service, settings)
    await runtime.start()
    child = await asyncio.create_subprocess_exec(
        sys.executable, __file__, "--subscriber", endpoint, "--seconds", str(seconds), "--warmup-s", str(warmup_s),
        stdout=asyncio.subprocess.PIPE, env={**os.environ, "BENCH_CPUS": ",".join(map(str, sorted(others or cpus)))},
    )  # fmt: skip
    try:
        await asyncio.sleep(warmup_s + 1.0)  # the subscriber's route, then the warm-up
        workers = service.workers
        frames0 = {n: w.stats().frames for n, w in workers.items()}
        cpu0 = {n: w.cpu_time_s() or 0.0 for n, w in workers.items()}
        sets0, incomplete0 = service.sets_published, service.sets_incomplete
        proc0, wall0 = time.process_time(), time.monotonic()
        service.recording = True
        await asyncio.sleep(seconds)
        service.recording = False
        wall = time.monotonic() - wall0
        proc_cpu = time.process_time() - proc0
        result: dict[str, Any] = {"cameras": {}}
        for name, worker in workers.items():
            lat = [v / 1e6 for v in service.first[name].values()]
            result["cameras"][name] = {
                "capture_fps": (worker.stats().frames - frames0[name]) / wall,
                "published_fps": len(service.first[name]) / wall,
                "cpu_core": ((worker.cpu_time_s() or 0.0) - cpu0[name]) / wall,
                "p50_ms": pct(lat, 50),
                "p99_ms": pct(lat, 99),
                "processing_ms": worker.stats().processing_ms,
                "drops": worker.stats().drops,
            }
        sets = service.sets_published - sets0
        result["sets_per_s"] = sets / wall
        result["complete_share"] = 1 - (service.sets_incomplete - incomplete0) / max(sets, 1)
        result["process_cores"] = proc_cpu / wall
        result["ticks_skipped"] = service.ticks_skipped
    finally:
        await runtime.stop()
    out, _ = await asyncio.wait_for(child.communicate(), warmup_s + seconds + 30)
    text = out.decode().strip()
    result["subscriber"] = json.loads(text.splitlines()[-1]) if text else {}
    return result


def pattern_cost_ms() -> float:
    """Milliseconds to draw one 1280x720 synthetic frame (part of each capture thread's CPU)."""
    config = SyntheticConfig(width_px=SIZE[0], height_px=SIZE[1], fps=FPS)
    source = SyntheticSource(config, SourceContext())
    start = time.thread_time()
    for n in range(200):
        source.render(n)
    return (time.thread_time() - start) / 200 * 1e3


def median(runs: list[dict[str, Any]], *path: str) -> float:
    values = []
    for run in runs:
        value: Any = run
        for key in path:
            value = value[key]
        values.append(float(value))
    return statistics.median(values)


def report(runs: list[dict[str, Any]], args: argparse.Namespace, cpus: set[int], command: str) -> str:
    cpu_model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), platform.processor())  # fmt: skip
    lines = [
        f"### Camera service: 3 x {SIZE[0]}x{SIZE[1]} @ {FPS:g} fps, cw90 + crop 720x720 + JPEG q90, 30 Hz sets",
        "",
        f"Host: {cpu_model}, {os.cpu_count()} CPUs; the service process pinned to CPUs {sorted(cpus)} "
        f"({len(cpus)} cores) with `os.sched_setaffinity`. Python {platform.python_version()}, OpenCV "
        f"{cv2.__version__}. Median of {len(runs)} run(s) of {args.seconds:g} s after {args.warmup_s:g} s "
        "warm-up; the subscriber is a second process.",
        "",
        "| camera | capture fps | published fps | capture thread CPU (cores) | processing ms | "
        "capture->publish p50 ms | p99 ms |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in NAMES:
        c = ("cameras", name)
        lines.append(
            f"| {name} | {median(runs, *c, 'capture_fps'):.1f} | {median(runs, *c, 'published_fps'):.1f} | "
            f"{median(runs, *c, 'cpu_core'):.3f} | {median(runs, *c, 'processing_ms'):.2f} | "
            f"{median(runs, *c, 'p50_ms'):.1f} | {median(runs, *c, 'p99_ms'):.1f} |"
        )
    cores = median(runs, "process_cores")
    lines += [
        "",
        f"- whole process: **{cores:.2f} of {len(cpus)} cores** ({cores / len(cpus):.0%}); frame sets "
        f"{median(runs, 'sets_per_s'):.1f}/s, {median(runs, 'complete_share'):.1%} complete",
        f"- subscriber (other process): {median(runs, 'subscriber', 'sets_per_s'):.1f} sets/s, capture->receive "
        f"p50 {median(runs, 'subscriber', 'p50_ms'):.1f} ms, p99 {median(runs, 'subscriber', 'p99_ms'):.1f} ms",
        f"- drawing one synthetic 1280x720 frame: {args.pattern_ms:.2f} ms of CPU (included in the capture "
        f"threads' share: {args.pattern_ms * FPS / 1e3:.3f} cores per camera)",
        "",
        f"Command: `{command}`",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--warmup-s", type=float, default=2.0)
    parser.add_argument("--cores", type=int, default=2, help="CPUs the service process is pinned to")
    parser.add_argument("--quick", action="store_true", help="1 run of 5 s")
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument("--subscriber", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.subscriber:
        pin({int(c) for c in os.environ.get("BENCH_CPUS", "0").split(",")})
        print(json.dumps(asyncio.run(subscriber(args.subscriber, args.seconds, args.warmup_s))))
        return 0
    if args.quick:
        args.runs, args.seconds = 1, 5.0
    available = sorted(os.sched_getaffinity(0))
    if len(available) < args.cores:
        parser.error(f"--cores {args.cores}: only {len(available)} CPUs available")
    cpus = set(available[-args.cores :])
    others = set(available) - cpus
    pin(cpus)
    args.pattern_ms = pattern_cost_ms()
    runs = []
    for i in range(args.runs):
        runs.append(asyncio.run(run_once(args.seconds, args.warmup_s, cpus, others)))
        sys.stderr.write(f"run {i + 1}/{args.runs}: {runs[-1]['process_cores']:.2f} cores\n")
    command = shlex.join([".venv/bin/python", "benchmarks/camera.py", *sys.argv[1:]])
    print(report(runs, args, cpus, command))
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "cpus": sorted(cpus), "command": command}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
