"""What the secure cell costs: mutual TLS (and the router's access control) against plain TCP, same invocation.

Two measurements, each interleaved round by round so drift in machine load hits every variant alike:

1. **Observation path.** The camera service's output: a typed ``FrameSet`` of three 256x256 RGB frames
   (~590 KB) on ``camera.frames``, published at 30 Hz by a session with the camera's identity and received by a
   subscriber process with the policy's, decoded and validated by the typed bus. Latency = the subscriber's
   arrival (``Received.received_monotonic_ns``) minus the publish time stamped in the header (both
   ``CLOCK_MONOTONIC`` of this host). Four variants: a direct peer link (``tcp`` vs ``tls`` with mutual
   authentication, the subscriber peer enforcing the access control) and through a ``vlacell router`` process
   (``tcp`` vs ``tls`` + the topic table's access control). Shared memory off in all (it would bypass the link).
2. **Capture to first motor command** through the whole cell (robot twin, camera service, policy service with
   the scripted expert, as ``vlacell up`` starts them), one pick-and-place episode per run, as in
   ``benchmarks/chunking.py``: for each chunk, the first ``robot.state`` that applies one of its steps minus the
   capture stamp of the frame set it was computed from (twin clock). Three variants: the plain peer network
   (``vlacell up``), the plain routed network (``vlacell up --router``) and the secure cell (``vlacell up
   --secure``).

Run from the repository root on an otherwise idle machine::

    .venv/bin/python benchmarks/tls.py                     # 3 rounds of each
    .venv/bin/python benchmarks/tls.py --rounds 1 --messages 150 --no-cell
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from vlacell.contracts.messages import CameraFrame, FrameSet, Header, PixelFormat
from vlacell.contracts.topics import CAMERA_FRAMES
from vlacell.core.bus import Bus
from vlacell.core.settings import BusSettings, ZenohMode
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.latency import percentile
from vlacell.tools.security import init

CELL = "tlsbench"
RATE_HZ = 30.0
PATH_VARIANTS = ("peer tcp", "peer tls", "routed tcp", "routed tls")


def settings(variant: str, role: str, endpoint: str, credentials: Path) -> BusSettings:
    """The bus settings of one side (``listen``: the subscriber peer; ``connect``: anyone else)."""
    secure = variant.endswith("tls")
    creds = credentials if secure else None
    if variant.startswith("peer") and role == "listen":
        return BusSettings(listen=(endpoint,), credentials=creds, shared_memory=False)
    mode = ZenohMode.CLIENT if variant.startswith("routed") else ZenohMode.PEER
    return BusSettings(mode=mode, connect=(endpoint,), credentials=creds, shared_memory=False)


def subscriber_main(settings_json: str, count: int, ready: Any, out: Any) -> None:
    """Child process: the policy's identity, typed subscription to camera.frames; returns latencies (ns)."""

    async def run() -> list[int]:
        bus = Bus(BusSettings.model_validate_json(settings_json), cell=CELL, service="policy")
        await bus.open()
        latencies: list[int] = []
        done = asyncio.Event()
        loop = asyncio.get_running_loop()

        def on(received: Any) -> None:
            latencies.append(received.received_monotonic_ns - received.message.header.stamp_ns)
            if len(latencies) >= count:
                loop.call_soon_threadsafe(done.set)

        bus.subscribe(CAMERA_FRAMES, callback=on)
        ready.set()
        try:
            await asyncio.wait_for(done.wait(), 120)
        finally:
            await bus.close()
        return latencies

    out.put(asyncio.run(run()))


def frame_set(seq: int, rng: np.random.Generator) -> FrameSet:
    header = Header(stamp_ns=time.monotonic_ns(), seq=seq, source="camera")
    frames = tuple(
        CameraFrame(
            header=header,
            camera=name,
            width_px=256,
            height_px=256,
            pixel_format=PixelFormat.RGB8,
            pixels=rng.integers(0, 256, (256, 256, 3), dtype=np.uint8),
        )
        for name in ("top", "side", "wrist")
    )
    return FrameSet(header=header, frames=frames, complete=True)


def path_round(variant: str, messages: int, warmup: int, credentials: Path) -> list[float]:
    """One series: ``warmup + messages`` frame sets at 30 Hz; the latencies of the last ``messages`` (us)."""
    proto = "tls" if variant.endswith("tls") else "tcp"
    endpoint = f"{proto}/127.0.0.1:{free_tcp_port()}"
    router = None
    if variant.startswith("routed"):
        secure = ["--bus.credentials", str(credentials)] if proto == "tls" else []
        router = subprocess.Popen([sys.executable, "-m", "vlacell.tools.cli", "router", "--cell", CELL,
                                   "--bus.listen", endpoint, "--http-port", "0", "--log-level", "WARNING",
                                   "--no-bus.shared-memory", *secure],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        _wait_port(int(endpoint.rsplit(":", 1)[1]))
    ctx = mp.get_context("spawn")
    ready, out = ctx.Event(), ctx.Queue()
    sub_role = "listen" if variant.startswith("peer") else "connect"
    child = ctx.Process(target=subscriber_main,
                        args=(settings(variant, sub_role, endpoint, credentials).model_dump_json(),
                              warmup + messages, ready, out))  # fmt: skip
    child.start()
    try:
        if not ready.wait(60):
            raise RuntimeError(f"{variant}: the subscriber did not come up")
        if variant.startswith("peer"):
            _wait_port(int(endpoint.rsplit(":", 1)[1]))
        asyncio.run(_publish(settings(variant, "connect", endpoint, credentials), warmup + messages))
        latencies = out.get(timeout=120)
    finally:
        child.join(10)
        if child.is_alive():
            child.kill()
        if router is not None:
            router.terminate()
            router.wait(10)
    return [v / 1000 for v in latencies[warmup:]]


async def _publish(bus_settings: BusSettings, count: int) -> int:
    bus = Bus(bus_settings, cell=CELL, service="camera")
    await bus.open()
    try:
        pub = bus.publisher(CAMERA_FRAMES)
        await pub.wait_matched(30)
        rng = np.random.default_rng(0)
        sets = [frame_set(i, rng) for i in range(4)]  # built ahead: the timing starts at put
        period = 1 / RATE_HZ
        start = time.monotonic()
        for i in range(count):
            template = sets[i % len(sets)]
            header = Header(stamp_ns=time.monotonic_ns(), seq=i, source="camera")
            pub.put(template.model_copy(update={"header": header}))
            delay = start + (i + 1) * period - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
        await asyncio.sleep(0.5)  # the last ones arrive
    finally:
        await bus.close()
    return count


def _wait_port(port: int, timeout_s: float = 30.0) -> None:
    import socket

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def cell_round(variant: str, credentials: Path, timeout_s: float) -> dict[str, Any]:
    """One pick-and-place episode through the whole cell; obs->action latencies (ms) and the outcome."""
    import dataclasses

    from chunking import one_episode

    from vlacell.tools.launch import Cell, CellPlan

    with tempfile.TemporaryDirectory(prefix="vlacell-tls-bench-") as tmp:
        plan = CellPlan(cell=f"tls{os.getpid()}", services=("robot", "camera", "policy"), http_ports={},
                        log_dir=Path(tmp), log_level="WARNING",
                        extra_args={"policy": ("--runner", '{"type": "scripted", "chunk_size": 30}')})  # fmt: skip
        if variant == "routed tcp":
            plan = dataclasses.replace(plan, router=True)
        elif variant == "secure (routed tls)":
            plan = dataclasses.replace(plan, credentials=credentials)
            os.environ["VLACELL_HTTP_TOKEN_FILE"] = str(credentials / "http_token")
        cell = Cell(plan)
        cell.start()
        try:
            cell.wait_ready(120)
            return asyncio.run(one_episode(cell, timeout_s, service="recorder"))
        finally:
            cell.stop()
            os.environ.pop("VLACELL_HTTP_TOKEN_FILE", None)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--messages", type=int, default=300, help="frame sets per observation series")
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--cell", action=argparse.BooleanOptionalAction, default=True,
                        help="also the whole-cell capture-to-command runs")  # fmt: skip
    parser.add_argument("--timeout-s", type=float, default=60.0)
    args = parser.parse_args()
    print(f"# {' '.join(shlex.quote(a) for a in sys.argv)}")
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="vlacell-tls-creds-") as tmp:
        credentials = Path(tmp)
        init(credentials)
        path: dict[str, list[list[float]]] = {v: [] for v in PATH_VARIANTS}
        for _ in range(args.rounds):
            for variant in PATH_VARIANTS:
                path[variant].append(path_round(variant, args.messages, args.warmup, credentials))
        print(f"\n## observation path: typed FrameSet (3 x 256x256 RGB, ~590 KB) at {RATE_HZ:.0f} Hz, "
              f"{args.messages} per series, {args.rounds} rounds (p50/p99 per round, median of rounds)")  # fmt: skip
        print("| variant | p50 us (median of rounds) | p99 us | p50 per round |")
        print("|---|---|---|---|")
        p50: dict[str, float] = {}
        for variant, rounds in path.items():
            p50s = [percentile(r, 0.5) for r in rounds]
            p99s = [percentile(r, 0.99) for r in rounds]
            p50[variant] = statistics.median(p50s)
            print(f"| {variant} | {p50[variant]:.0f} | {statistics.median(p99s):.0f} | "
                  f"{', '.join(f'{v:.0f}' for v in p50s)} |")  # fmt: skip
        print(f"\ntls / tcp p50: peer x{p50['peer tls'] / p50['peer tcp']:.2f}, "
              f"routed x{p50['routed tls'] / p50['routed tcp']:.2f}")  # fmt: skip
        if args.cell:
            variants = ("peer tcp (vlacell up)", "routed tcp", "secure (routed tls)")
            cell: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
            for _ in range(args.rounds):
                for variant in variants:
                    cell[variant].append(cell_round(variant, credentials, args.timeout_s))
            print(f"\n## capture -> first motor command through the whole cell (scripted expert, 30-step chunks), "
                  f"{args.rounds} runs per variant, percentiles over all chunks")  # fmt: skip
            print("| variant | success | obs->action p50 ms | p99 ms | chunks | episode s (median) |")
            print("|---|---|---|---|---|---|")
            p50c: dict[str, float] = {}
            for variant, runs in cell.items():
                lat = [v for r in runs for v in r["obs_to_action_ms"]]
                p50c[variant] = percentile(lat, 0.5)
                print(f"| {variant} | {sum(r['success'] for r in runs)}/{len(runs)} | {p50c[variant]:.1f} | "
                      f"{percentile(lat, 0.99):.1f} | {len(lat)} | "
                      f"{statistics.median(r['episode_s'] for r in runs):.1f} |")  # fmt: skip
            print(f"\nsecure / routed tcp p50: x{p50c['secure (routed tls)'] / p50c['routed tcp']:.2f}; "
                  f"secure / peer tcp: x{p50c['secure (routed tls)'] / p50c['peer tcp (vlacell up)']:.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
