"""The recorder service under the reference load, and replay throughput (issue 6).

Recording: the recorder runs as its own process (``python -m vlacell.tools.cli recorder``, a Zenoh peer listening on
loopback TCP, multicast scouting off). Two load-generator processes connect to it and publish with the
project's bus API, paced on an absolute schedule (a tick more than one period late is skipped and counted):

- ``camera.frames``: a ``FrameSet`` of 3 JPEG ``CameraFrame`` (1280x720) at 30 Hz, stamps = now. The JPEGs are
  pre-encoded with OpenCV (quality 90) from textured, noisy synthetic images, 8 distinct ones per camera, about
  170 KB each, cycled (so no two consecutive frames of a camera are alike and no chunk holds a repeat);
- ``robot.state``: a ``RobotState`` at 125 Hz (joints and TCP pose moving, stamps = now).

One run: start the recorder (``--compression zstd | lz4 | none``), wait for ``/readyz``, start the generators and
wait until they see the recorder, ``POST /episodes``, release the generators for ``--seconds``, wait until the
recorder has written everything it received (``GET /episodes/{id}`` counts stop changing), ``POST
/episodes/{id}/stop``, then open the file (``vlacell.mcap.reader.open_episode``) and compare its message
count per key with what the generators sent:

- lost = sent - in the file (the bus's drop-on-congestion and the recorder's queue together); the episode's
  ``dropped`` field (recorder queue full) is reported on its own. Target: 0;
- recorder CPU: ``/proc/<pid>/stat`` utime + stime over the load window, in % of one core (and per thread
  name from ``/proc/<pid>/task``); also CPU seconds per recorded second including the drain after the load;
- MB/s written: file size / the recording's span (first to last log time); the queue high-water mark from
  ``/metrics`` (``vlacell_recorder_queued``, polled every 0.25 s).

The three compressions are interleaved (run 1: zstd, lz4, none; run 2: ...); medians over runs and ratios vs
zstd (the default).

Replay: ``vlacell replay FILE --max`` (and ``--rate 1`` for comparison) of the files of the first run into a
subscriber process (raw subscription of the cell, a callback counting messages): messages/s (replay's own
timing loop) and x real time (the recording's span / replay's elapsed time), delivered / sent, the replay
process's CPU; medians over runs.

Writer alone (``--writer-only``): CPU ms per message of the converter and of ``EpisodeWriter.write`` per
compression, in this process on one thread, for the same payloads: what the recorder's writer thread costs.

Run from the repository root::

    .venv/bin/python benchmarks/recorder.py                         # 3 runs x 3 compressions of 20 s, ~8 min
    .venv/bin/python benchmarks/recorder.py --runs 1 --seconds 3    # smoke run
    .venv/bin/python benchmarks/recorder.py --writer-only           # EpisodeWriter alone, in process, ~20 s
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import re
import resource
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path
from typing import IO, Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vlacell.contracts.messages import CameraFrame, ControlMode, FrameSet, Header, PixelFormat, RobotState
from vlacell.contracts.topics import cell_pattern, topic
from vlacell.core.bus import Bus, RawSample
from vlacell.core.settings import BusSettings
from vlacell.tools.buscheck import free_tcp_port
from vlacell.tools.launch import probe

CAMERAS = ("top", "side", "wrist")
WIDTH, HEIGHT = 1280, 720
CAMERA_HZ = 30.0
STATE_HZ = 125.0
POOL = 8  # distinct JPEGs per camera
COMPRESSIONS = ("zstd", "lz4", "none")
NO_EPISODE = "no-episode"  # baseline: the same load, no episode running
CLK_TCK = os.sysconf("SC_CLK_TCK")
ROOT = Path(__file__).resolve().parents[1]


# -- load generators (child processes) -------------------------------------------------------------------


def jpeg_pool(camera_index: int) -> list[bytes]:
    """``POOL`` distinct 1280x720 JPEGs (q90): smooth colour field + texture + shapes + sigma-2 noise."""
    import cv2
    import numpy as np

    out = []
    for n in range(POOL):
        rng = np.random.default_rng(1000 * camera_index + n)
        low = rng.integers(0, 256, (9, 16, 3), dtype=np.uint8)
        base = cv2.resize(low, (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC).astype(np.float32)
        texture = rng.integers(0, 256, (90, 160, 3), dtype=np.uint8)
        texture_f = cv2.resize(texture, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        image = (0.7 * base + 0.3 * texture_f).astype(np.uint8)
        for _ in range(12):
            x, y = int(rng.integers(0, WIDTH - 80)), int(rng.integers(0, HEIGHT - 40))
            w, h = int(rng.integers(20, 200)), int(rng.integers(20, 200))
            cv2.rectangle(image, (x, y), (x + w, y + h), tuple(int(c) for c in rng.integers(0, 256, 3)), -1)
        for _ in range(8):
            centre = (int(rng.integers(0, WIDTH)), int(rng.integers(0, HEIGHT)))
            colour = tuple(int(c) for c in rng.integers(0, 256, 3))
            cv2.circle(image, centre, int(rng.integers(10, 80)), colour, 3)
        cv2.putText(image, f"{CAMERAS[camera_index]} {n}", (40, 80), cv2.FONT_HERSHEY_SIMPLEX, 2,
                    (255, 255, 255), 3)  # fmt: skip
        noise = np.asarray(rng.normal(0.0, 2.0, size=image.shape)).astype(np.int16)
        image = np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        out.append(buf.tobytes())
    return out


def robot_state(header: Header, t: float) -> RobotState:
    """A plausible moving state at time ``t`` (s)."""
    joints = tuple(0.5 * math.sin(t * (0.3 + 0.1 * j) + j) for j in range(6))
    speeds = tuple(0.5 * (0.3 + 0.1 * j) * math.cos(t * (0.3 + 0.1 * j) + j) for j in range(6))
    yaw = 0.5 * math.sin(0.2 * t)
    return RobotState(
        header=header,
        joint_positions_rad=joints,
        joint_velocities_radps=speeds,
        tcp_position_m=(0.6 + 0.1 * math.sin(t), 0.1 * math.cos(t), 0.4),
        tcp_orientation_xyzw=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
        tcp_linear_mps=(0.1 * math.cos(t), -0.1 * math.sin(t), 0.0),
        tcp_angular_radps=(0.0, 0.0, 0.1 * math.cos(0.2 * t)),
        gripper_position_m=0.0125 + 0.0125 * math.sin(0.5 * t),
        mode=ControlMode.TWIST,
        applied_linear_mps=(0.1 * math.cos(t), -0.1 * math.sin(t), 0.0),
        applied_angular_radps=(0.0, 0.0, 0.1 * math.cos(0.2 * t)),
        applied_gripper_position_m=0.0125,
    )


async def generate(kind: str, endpoint: str, cell: str, seconds: float) -> None:
    """Generator process: connect, wait for the recorder, print ``ready``, wait for ``go`` on stdin, publish
    on an absolute schedule for ``seconds``, print the stats (JSON line), close."""
    bus = Bus(BusSettings(connect=(endpoint,), multicast_scouting=False), cell=cell, service=f"bench-{kind}")
    await bus.open()
    try:
        if kind == "camera":
            pools = [jpeg_pool(i) for i in range(len(CAMERAS))]
            pub = bus.publisher(topic("camera.frames"))
            period = 1 / CAMERA_HZ
        else:
            pools = []
            pub = bus.publisher(topic("robot.state"))
            period = 1 / STATE_HZ
        await bus.wait_for_service("recorder", timeout_s=15)
        await asyncio.sleep(1.0)  # the recorder's subscription has reached this session
        print("ready", flush=True)
        line = await asyncio.to_thread(sys.stdin.readline)
        if line.strip() != "go":
            return
        cpu0 = time.process_time()
        t0 = time.monotonic() + 0.01
        tick = sent = skipped = 0
        lateness: list[float] = []
        build_s = 0.0
        while True:
            target = t0 + tick * period
            if target - t0 >= seconds - 1e-9:
                break
            delay = target - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            late = time.monotonic() - target
            if late > period:  # more than a tick behind: skip the ticks missed, go on from now
                missed = int(late / period)
                skipped += missed
                tick += missed
                continue
            built = time.perf_counter()
            if kind == "camera":
                now = time.time_ns()
                frames = tuple(
                    CameraFrame(header=Header(stamp_ns=now, seq=tick, source="bench-camera", frame_id=name),
                                camera=name, width_px=WIDTH, height_px=HEIGHT, pixel_format=PixelFormat.JPEG,
                                jpeg=pools[i][tick % POOL])
                    for i, name in enumerate(CAMERAS)
                )  # fmt: skip
                pub.put(FrameSet(header=pub.header(stamp_ns=now), frames=frames, complete=True))
            else:
                pub.put(robot_state(pub.header(), tick * period))
            build_s += time.perf_counter() - built
            lateness.append(late)
            sent += 1
            tick += 1
        elapsed = time.monotonic() - t0
        counters = next(c for c in bus.counters() if c["key"] == pub.key)
        lateness.sort()
        stats = {
            "kind": kind,
            "key": pub.key,
            "sent": sent,
            "skipped": skipped,
            "elapsed_s": elapsed,
            "rate_hz": sent / seconds,
            "target_hz": 1 / period,
            "late_p50_ms": lateness[len(lateness) // 2] * 1e3 if lateness else float("nan"),
            "late_p99_ms": lateness[int(0.99 * (len(lateness) - 1))] * 1e3 if lateness else float("nan"),
            "put_ms_mean": build_s / max(sent, 1) * 1e3,
            "cpu_share": (time.process_time() - cpu0) / elapsed,
            "bytes_per_message": counters["bytes_sent"] / max(sent, 1),
            "jpeg_bytes_mean": statistics.mean(len(j) for p in pools for j in p) if pools else 0.0,
        }
        print(json.dumps(stats), flush=True)
    finally:
        await bus.close()


async def count(listen: str, cell: str) -> None:
    """Replay subscriber process: count every message of the cell (raw callback) until ``done`` on stdin."""
    bus = Bus(BusSettings(listen=(listen,), multicast_scouting=False), cell=cell, service="bench-counter")
    await bus.open()
    counts: dict[str, int] = {}
    times: list[int] = []  # first and last receive time (monotonic ns)
    lock = threading.Lock()

    def on_sample(sample: RawSample) -> None:
        with lock:
            counts[sample.key] = counts.get(sample.key, 0) + 1
            if not times:
                times.extend((sample.received_monotonic_ns, sample.received_monotonic_ns))
            times[1] = sample.received_monotonic_ns

    try:
        bus.subscribe_raw(cell_pattern(cell), callback=on_sample)
        print("ready", flush=True)
        await asyncio.to_thread(sys.stdin.readline)
        await asyncio.sleep(0.5)
        with lock:
            span = (times[1] - times[0]) / 1e9 if times else 0.0
            print(json.dumps({"counts": counts, "span_s": span}), flush=True)
    finally:
        await bus.close()


# -- the orchestrator ------------------------------------------------------------------------------------


def cpu_s(pid: int) -> float:
    """utime + stime of a process (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread name (threads of one name summed)."""
    out: dict[str, float] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            text = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        name = text[text.index("(") + 1 : text.rindex(")")]
        name = re.sub(r"[-_ ]?\d+$", "-N", name)
        fields = text.rsplit(")", 1)[1].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def http(method: str, url: str, body: dict[str, Any] | None = None, timeout_s: float = 60) -> Any:
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(
        url, data=data, method=method, headers={"content-type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=timeout_s) as response:
        return json.loads(response.read())


_LABEL = re.compile(r'(\w+)="([^"]*)"')


def raw_received(url: str) -> int:
    """Messages the recorder's raw subscription has received so far (``vlacell_bus_messages_total``)."""
    with urllib.request.urlopen(f"{url}/metrics", timeout=5) as response:
        text = response.read().decode()
    for line in text.splitlines():
        if line.startswith("vlacell_bus_messages_total{"):
            labels = dict(_LABEL.findall(line[: line.rindex("}")]))
            if labels.get("topic") == "*raw*" and labels.get("direction") == "received":
                return int(float(line.rsplit(" ", 1)[1]))
    raise KeyError("no raw subscription counter in /metrics")


class MetricsPoller(threading.Thread):
    """Polls ``/metrics`` every ``period_s``: the high-water mark of ``vlacell_recorder_queued``."""

    def __init__(self, url: str, period_s: float = 0.25) -> None:
        super().__init__(daemon=True)
        self.url, self.period_s = url, period_s
        self.stopping = threading.Event()
        self.max_queued = 0.0
        self.polls = 0

    def run(self) -> None:
        while not self.stopping.wait(self.period_s):
            with urllib.request.urlopen(f"{self.url}/metrics", timeout=5) as response:
                text = response.read().decode()
            for line in text.splitlines():
                if line.startswith("vlacell_recorder_queued"):
                    self.max_queued = max(self.max_queued, float(line.rsplit(" ", 1)[1]))
            self.polls += 1


def readline(stream: IO[bytes], timeout_s: float, what: str) -> str:
    """One line from a child's stdout within ``timeout_s``. Raises ``RuntimeError`` on EOF or timeout."""
    result: list[bytes] = []
    reader = threading.Thread(target=lambda: result.append(stream.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if not result or not result[0]:
        raise RuntimeError(f"{what}: no line within {timeout_s:.0f} s (exited or stuck)")
    return result[0].decode().strip()


def child(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, __file__, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            cwd=ROOT)  # fmt: skip


def stop(proc: subprocess.Popen[bytes], grace_s: float = 0.0, timeout_s: float = 10) -> int:
    """Let ``proc`` exit on its own for ``grace_s``, then SIGINT, then SIGKILL after ``timeout_s``."""
    try:
        return proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        pass
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def record_once(compression: str, seconds: float, directory: Path, log_dir: Path) -> dict[str, Any]:
    """One recording run (see the module docstring). ``compression`` ``NO_EPISODE``: the same load with no
    episode running (the recorder only receives: its raw subscription stays declared), CPU only."""
    episode_on = compression != NO_EPISODE
    cell = f"benchrec{os.getpid()}"
    bus_port, http_port = free_tcp_port(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{bus_port}"
    url = f"http://127.0.0.1:{http_port}"
    argv = [sys.executable, "-m", "vlacell.tools.cli", "recorder", "--cell", cell, "--bus.listen", endpoint,
            "--no-bus.multicast-scouting", "--http-port", str(http_port), "--recordings-dir", str(directory),
            "--compression", compression if episode_on else "zstd", "--log-level", "WARNING"]  # fmt: skip
    log_path = log_dir / f"recorder-{compression}-{time.time_ns()}.log"
    with log_path.open("wb") as sink:
        recorder = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=sink, stderr=subprocess.STDOUT,
                                    cwd=ROOT, start_new_session=True)  # fmt: skip
    generators: list[subprocess.Popen[bytes]] = []
    poller = MetricsPoller(url)
    try:
        deadline = time.monotonic() + 60
        while not probe(f"{url}/readyz")[0]:
            if recorder.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"recorder did not become ready:\n{log_path.read_text()[-2000:]}")
            time.sleep(0.2)
        for kind in ("camera", "state"):
            generators.append(child("--generator", kind, endpoint, cell, str(seconds)))
        for gen, kind in zip(generators, ("camera", "state"), strict=True):
            if readline(gen.stdout, 60, f"{kind} generator") != "ready":  # type: ignore[arg-type]
                raise RuntimeError(f"{kind} generator did not get ready")
        if episode_on:
            episode = http("POST", f"{url}/episodes", {"task": "recorder benchmark", "tags": [compression]})
        time.sleep(0.2)  # the start event has reached the recorder's own subscription
        received0 = raw_received(url)
        poller.start()
        threads0 = thread_cpu(recorder.pid)
        cpu0, t0 = cpu_s(recorder.pid), time.monotonic()
        for gen in generators:
            assert gen.stdin is not None
            gen.stdin.write(b"go\n")
            gen.stdin.flush()
        sent = [json.loads(readline(g.stdout, seconds + 60, "generator")) for g in generators]  # type: ignore[arg-type]
        cpu1, t1 = cpu_s(recorder.pid), time.monotonic()
        threads1 = thread_cpu(recorder.pid)
        wall = t1 - t0
        threads = {n: (threads1.get(n, 0.0) - threads0.get(n, 0.0)) / wall for n in threads1}
        threads_pct = {n: v * 100 for n, v in sorted(threads.items(), key=lambda kv: -kv[1]) if v > 0}
        if not episode_on:
            poller.stopping.set()
            poller.join()
            return {"compression": compression, "generators": {s["kind"]: s for s in sent},
                    "received": raw_received(url) - received0, "cpu_pct": (cpu1 - cpu0) / wall * 100,
                    "threads_pct": threads_pct}  # fmt: skip
        # drain: until the recorder's counts stop changing (everything received is written)
        expected = sum(s["sent"] for s in sent)
        last, changed = -1, time.monotonic()
        while time.monotonic() - t1 < 120:
            info = http("GET", f"{url}/episodes/{episode['id']}")
            written = sum(n for k, n in info["messages"].items() if k in {s["key"] for s in sent})
            if written != last:
                last, changed = written, time.monotonic()
            if written >= expected or time.monotonic() - changed > 2.0:
                break
            time.sleep(0.1)
        cpu2, t2 = cpu_s(recorder.pid), changed
        received = raw_received(url) - received0
        poller.stopping.set()
        poller.join()
        stopped = http("POST", f"{url}/episodes/{episode['id']}/stop", {"outcome": "success"})
        path = directory / stopped["file"]
        from vlacell.mcap.reader import open_episode

        recorded = open_episode(path)
        in_file = recorded.topics()
        span_s = recorded.duration_ns / 1e9
        size = path.stat().st_size
        lost = {s["kind"]: s["sent"] - in_file.get(s["key"], 0) for s in sent}
        in_file_total = sum(in_file.get(s["key"], 0) for s in sent)
        return {
            "compression": compression,
            "file": str(path),
            "generators": {s["kind"]: s for s in sent},
            "in_file": {s["kind"]: in_file.get(s["key"], 0) for s in sent},
            "lost": lost,
            "lost_total": sum(lost.values()),
            "lost_on_bus": expected - received,  # sent, never reached the recorder's session
            "lost_in_recorder": received - in_file_total,  # received, not in the file
            "dropped_field": stopped["dropped"],
            "status": stopped["status"],
            "error": stopped["error"],
            "cpu_pct": (cpu1 - cpu0) / wall * 100,
            "cpu_s_per_s": (cpu2 - cpu0) / seconds,
            "threads_pct": threads_pct,
            "drain_s": t2 - t1,
            "file_mb": size / 1e6,
            "span_s": span_s,
            "mb_per_s": size / 1e6 / seconds,
            "payload_mb_per_s": sum(s["sent"] * s["bytes_per_message"] for s in sent) / 1e6 / seconds,
            "max_queued": poller.max_queued,
            "metric_polls": poller.polls,
        }
    finally:
        poller.stopping.set()
        for gen in generators:
            stop(gen, grace_s=5)
        stop(recorder)


REPLAY_LINE = re.compile(r"sent (\d+) messages on (\d+) keys in ([\d.]+) s")


def replay_once(path: Path, rate: str, span_s: float) -> dict[str, Any]:
    """Replay ``path`` (``rate`` "max" or a factor) into a counting subscriber process."""
    cell = f"benchrep{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    counter = child("--counter", endpoint, cell)
    try:
        if readline(counter.stdout, 60, "counter") != "ready":  # type: ignore[arg-type]
            raise RuntimeError("counter did not get ready")
        timing = ["--max"] if rate == "max" else ["--rate", rate]
        argv = [sys.executable, "-m", "vlacell.tools.cli", "replay", str(path), *timing, "--cell", cell,
                "--bus.connect", endpoint, "--no-bus.multicast-scouting", "--log-level", "WARNING"]  # fmt: skip
        usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        began = time.monotonic()
        done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=span_s * 3 + 120)
        wall = time.monotonic() - began
        usage1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            raise RuntimeError(f"replay failed ({done.returncode}):\n{done.stderr[-2000:]}")
        match = REPLAY_LINE.search(done.stdout)
        if match is None:
            raise RuntimeError(f"no summary line from replay:\n{done.stdout}\n{done.stderr[-2000:]}")
        sent, elapsed = int(match.group(1)), float(match.group(3))
        late = re.search(r"lateness p99 ([\d.]+) ms", done.stdout)
        assert counter.stdin is not None
        counter.stdin.write(b"done\n")
        counter.stdin.flush()
        received = json.loads(readline(counter.stdout, 30, "counter"))  # type: ignore[arg-type]
        cpu = (usage1.ru_utime + usage1.ru_stime) - (usage0.ru_utime + usage0.ru_stime)
        return {
            "rate": rate,
            "file": str(path),
            "sent": sent,
            "received": sum(received["counts"].values()),
            "elapsed_s": elapsed,
            "process_wall_s": wall,
            "msgs_per_s": sent / elapsed,
            "x_real_time": span_s / elapsed,
            "subscriber_span_s": received["span_s"],
            "x_real_time_subscriber": span_s / received["span_s"] if received["span_s"] else float("nan"),
            "cpu_s": cpu,
            "cpu_pct_process": cpu / wall * 100,
            "late_p99_ms": float(late.group(1)) if late else None,
        }
    finally:
        stop(counter, grace_s=5)


def writer_costs(
    framesets: int = 300, states: int = 1250, paced_s: float = 5.0
) -> dict[str, dict[str, float]]:
    """In this process, one thread: CPU ms per message of ``Converter.convert`` alone and of
    ``EpisodeWriter.write`` (convert + MCAP + chunk compression + file write, closing included) per compression,
    for the benchmark's frame set and robot state payloads, back to back; then the writer paced like the real
    load for ``paced_s`` (``paced_pct``: its CPU over that wall time, % of one core)."""
    from vlacell.contracts.messages import encode, encoding_of
    from vlacell.mcap.convert import Converter
    from vlacell.mcap.writer import EpisodeWriter

    pools = [jpeg_pool(i) for i in range(len(CAMERAS))]
    stamp = time.time_ns()
    sets = [
        encode(FrameSet(header=Header(stamp_ns=stamp, seq=n, source="bench"), complete=True, frames=tuple(
            CameraFrame(header=Header(stamp_ns=stamp, seq=n, source="bench", frame_id=name), camera=name,
                        width_px=WIDTH, height_px=HEIGHT, pixel_format=PixelFormat.JPEG, jpeg=pools[i][n])
            for i, name in enumerate(CAMERAS))))
        for n in range(POOL)
    ]  # fmt: skip
    robot = [
        encode(robot_state(Header(stamp_ns=stamp, seq=n, source="bench"), n / STATE_HZ)) for n in range(250)
    ]
    loads = {
        "frame set": (sets, "vlacell/b/camera/frames", encoding_of(FrameSet), framesets, 1 / CAMERA_HZ),
        "robot state": (robot, "vlacell/b/robot/state", encoding_of(RobotState), states, 1 / STATE_HZ),
    }
    out: dict[str, dict[str, float]] = {}
    converter = Converter()
    for kind, (payloads, key, encoding, n, _) in loads.items():
        began = time.thread_time()
        for i in range(n):
            converter.convert(key, payloads[i % len(payloads)], encoding, stamp + i)
        out.setdefault("convert only", {})[kind] = (time.thread_time() - began) / n * 1e3
    with tempfile.TemporaryDirectory(prefix="vlacell-bench-writer-") as tmp:
        for comp in COMPRESSIONS:
            for kind, (payloads, key, encoding, n, period) in loads.items():
                writer = EpisodeWriter(Path(tmp) / f"{comp}-{kind}.mcap".replace(" ", "-"), compression=comp)
                began = time.thread_time()
                for i in range(n):
                    writer.write(key, payloads[i % len(payloads)], encoding, stamp + int(i * period * 1e9))
                writer.close()
                out.setdefault(comp, {})[kind] = (time.thread_time() - began) / n * 1e3
                writer.path.unlink()
            # paced like the real load: frame sets at 30 Hz and states at 125 Hz, merged, absolute schedule
            schedule = sorted([(k / CAMERA_HZ, "frame set", k) for k in range(int(paced_s * CAMERA_HZ))]
                              + [(k / STATE_HZ, "robot state", k) for k in range(int(paced_s * STATE_HZ))])  # fmt: skip
            writer = EpisodeWriter(Path(tmp) / f"{comp}-paced.mcap", compression=comp)
            began, t0 = time.thread_time(), time.monotonic()
            for at, kind, k in schedule:
                delay = t0 + at - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                payloads, key, encoding, _, _ = loads[kind]
                writer.write(key, payloads[k % len(payloads)], encoding, time.time_ns())
            writer.close()
            out[comp]["paced_pct"] = (time.thread_time() - began) / (time.monotonic() - t0) * 100
            writer.path.unlink()
    return out


def writer_report(costs: dict[str, dict[str, float]], command: str) -> str:
    lines = [
        "### Writer alone (in process, one thread, CPU ms per message)",
        "",
        f"Command: `{command}`",
        "",
        f"| step | frame set ms | robot state ms | implied % of one core at {CAMERA_HZ:g} + {STATE_HZ:g} Hz "
        "(back to back costs) | measured % of one core, paced like the load |",
        "|---|---:|---:|---:|---:|",
    ]
    for step, c in costs.items():
        implied = (c["frame set"] * CAMERA_HZ + c["robot state"] * STATE_HZ) / 10
        label = step if step == "convert only" else f"`EpisodeWriter.write`, {step}"
        paced = f"{c['paced_pct']:.0f}" if "paced_pct" in c else "-"
        lines.append(f"| {label} | {c['frame set']:.2f} | {c['robot state']:.3f} | {implied:.0f} | {paced} |")
    return "\n".join(lines)


# -- report ----------------------------------------------------------------------------------------------


def med(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def spread(values: list[float], fmt: str) -> str:
    return f"{format(med(values), fmt)} [{format(min(values), fmt)}-{format(max(values), fmt)}]"


def machine_line(load_start: tuple[float, float, float], started: str) -> str:
    cpu_model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), platform.processor())  # fmt: skip
    load_end = os.getloadavg()
    return (f"Machine: {cpu_model}, {os.cpu_count()} CPUs, Linux {platform.release()}; Python "
            f"{platform.python_version()}, eclipse-zenoh {version('eclipse-zenoh')}, mcap {version('mcap')}, "
            f"zstandard {version('zstandard')}, lz4 {version('lz4')}. Started {started} UTC, load average "
            f"{load_start[0]:.2f} at start, {load_end[0]:.2f} at the end.")  # fmt: skip


def report(record: dict[str, list[dict[str, Any]]], replays: dict[str, list[dict[str, Any]]],
           args: argparse.Namespace, header: str, command: str) -> str:  # fmt: skip
    runs = len(record["zstd"]) if "zstd" in record else len(next(iter(record.values())))
    lines = [
        f"### Recording: 3 x {WIDTH}x{HEIGHT} JPEG @ {CAMERA_HZ:g} Hz + robot.state @ {STATE_HZ:g} Hz, "
        f"{args.seconds:g} s per episode, {runs} interleaved run(s) per compression",
        "",
        header,
        "",
        f"Command: `{command}`",
        "",
        "Medians over runs, [min-max]; lost and dropped are totals over the runs. Lost = sent by the generators "
        "- messages in the file (both keys), split into never received by the recorder's Zenoh session (its "
        "raw subscription counter) / received but not in the file; 'dropped' = the episodes' `dropped` field "
        "(recorder queue full). CPU = the recorder process over the load window, % of one core. MB/s = file "
        "size / load seconds. Drain = load end until the last message was written.",
        "",
        "| compression | sent per run (frame sets / states) | lost (bus / recorder) | dropped | recorder CPU % "
        "| CPU-s per load s (incl. drain) | MB/s written | file MB | queue high-water | drain s | CPU vs zstd "
        "| MB/s vs zstd |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    base = record.get("zstd")
    recording = {c: rs for c, rs in record.items() if c != NO_EPISODE}
    for comp, rs in recording.items():
        cpu = [r["cpu_pct"] for r in rs]
        mbs = [r["mb_per_s"] for r in rs]
        sent = f"{med([r['generators']['camera']['sent'] for r in rs]):.0f} / " \
               f"{med([r['generators']['state']['sent'] for r in rs]):.0f}"  # fmt: skip
        if base:
            cpu_ratio = med([r["cpu_pct"] / b["cpu_pct"] for r, b in zip(rs, base, strict=False)])
            mb_ratio = med([r["mb_per_s"] / b["mb_per_s"] for r, b in zip(rs, base, strict=False)])
            ratios = f"{cpu_ratio:.2f}x | {mb_ratio:.2f}x"
        else:
            ratios = "- | -"
        lines.append(
            f"| {comp} | {sent} | {sum(r['lost_total'] for r in rs)} ({sum(r['lost_on_bus'] for r in rs)} / "
            f"{sum(r['lost_in_recorder'] for r in rs)}) | {sum(r['dropped_field'] for r in rs)} | "
            f"{spread(cpu, '.0f')} | {med([r['cpu_s_per_s'] for r in rs]):.2f} | {spread(mbs, '.2f')} | "
            f"{med([r['file_mb'] for r in rs]):.0f} | {max(r['max_queued'] for r in rs):.0f} | "
            f"{med([r['drain_s'] for r in rs]):.2f} | {ratios} |"
        )
    allruns = [r for rs in record.values() for r in rs]
    payload = med([r["payload_mb_per_s"] for rs in recording.values() for r in rs])
    lines += ["", f"Bus payload offered: {payload:.2f} MB/s (encoded messages, both keys).", ""]
    if NO_EPISODE in record:
        rs = record[NO_EPISODE]
        sent_total = sum(g["sent"] for r in rs for g in r["generators"].values())
        lines += [
            f"Baseline, same load with no episode running (the recorder's raw subscription still receives and "
            f"copies every sample, then drops it): recorder CPU {spread([r['cpu_pct'] for r in rs], '.0f')} % "
            f"of one core; received {sum(r['received'] for r in rs)} of {sent_total} sent.",
            "",
        ]
    # per-thread CPU (median over all runs of each compression)
    lines += [
        "Recorder CPU by thread name (% of one core, median over runs; Python threads share one name):",
        "",
    ]
    lines += ["| compression | threads |", "|---|---|"]
    for comp, rs in record.items():
        names = sorted({n for r in rs for n in r["threads_pct"]},
                       key=lambda n: -med([r["threads_pct"].get(n, 0.0) for r in rs]))  # fmt: skip
        parts = [f"{n} {med([r['threads_pct'].get(n, 0.0) for r in rs]):.0f}" for n in names[:6]]
        lines.append(f"| {comp} | {', '.join(parts)} |")
    lines += [
        "",
        "Load generators (separate processes, absolute schedule; medians over all runs):",
        "",
        "| generator | target Hz | achieved Hz | skipped ticks (total) | lateness p50 / p99 ms | build + put ms "
        "| CPU % of one core | bytes per message |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for kind in ("camera", "state"):
        gs = [r["generators"][kind] for r in allruns]
        lines.append(
            f"| {kind} | {gs[0]['target_hz']:g} | {spread([g['rate_hz'] for g in gs], '.2f')} | "
            f"{sum(g['skipped'] for g in gs)} | {med([g['late_p50_ms'] for g in gs]):.2f} / "
            f"{med([g['late_p99_ms'] for g in gs]):.2f} | {med([g['put_ms_mean'] for g in gs]):.2f} | "
            f"{med([g['cpu_share'] * 100 for g in gs]):.0f} | {med([g['bytes_per_message'] for g in gs]):,.0f} |"
        )
    jpeg = med([r["generators"]["camera"]["jpeg_bytes_mean"] for r in allruns])
    lines += ["", f"JPEG pool: {POOL} per camera, mean {jpeg / 1e3:.0f} KB.", ""]
    if replays:
        lines += [
            "### Replay: `vlacell replay FILE` into a counting subscriber process",
            "",
            "msgs/s and x real time from replay's own timing loop (file span / replay's elapsed time, which "
            "includes filling its 512-message read-ahead); 'subscriber' = file span / first-to-last arrival in "
            "the subscriber; delivered = counted by the subscriber / sent (totals); CPU = the replay process "
            "(start-up included), CPU-s and % of one core over the process's wall time. Medians over runs, "
            "[min-max].",
            "",
            "| file | mode | runs | messages | msgs/s | x real time | x real time (subscriber) | delivered / sent "
            "| replay CPU s (% of one core) | lateness p99 ms | process wall s |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for label, rs in replays.items():
            comp, mode = label.split(":")
            late = [r["late_p99_ms"] for r in rs if r["late_p99_ms"] is not None]
            lines.append(
                f"| {comp} | {'--max' if mode == 'max' else '--rate ' + mode} | {len(rs)} | "
                f"{med([r['sent'] for r in rs]):.0f} | {spread([r['msgs_per_s'] for r in rs], ',.0f')} | "
                f"{spread([r['x_real_time'] for r in rs], '.2f')} | "
                f"{med([r['x_real_time_subscriber'] for r in rs]):.2f} | "
                f"{sum(r['received'] for r in rs)}/{sum(r['sent'] for r in rs)} | "
                f"{med([r['cpu_s'] for r in rs]):.1f} ({med([r['cpu_pct_process'] for r in rs]):.0f}) | "
                f"{f'{med(late):.2f}' if late else '-'} | "
                f"{med([r['process_wall_s'] for r in rs]):.1f} |"
            )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--compressions", nargs="+", default=list(COMPRESSIONS), choices=COMPRESSIONS)
    parser.add_argument("--replay-runs", type=int, default=None, help="default: --runs")
    parser.add_argument("--no-replay", action="store_true")
    parser.add_argument("--no-baseline", action="store_true", help="skip the no-episode (receive only) runs")
    parser.add_argument("--writer-only", action="store_true", help="only the in-process writer costs")
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument("--generator", nargs=4, metavar=("KIND", "ENDPOINT", "CELL", "SECONDS"),
                        help=argparse.SUPPRESS)  # fmt: skip
    parser.add_argument("--counter", nargs=2, metavar=("ENDPOINT", "CELL"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.generator:
        kind, endpoint, cell, seconds = args.generator
        asyncio.run(generate(kind, endpoint, cell, float(seconds)))
        return 0
    if args.counter:
        asyncio.run(count(*args.counter))
        return 0
    load_start = os.getloadavg()
    started = datetime.now(UTC).strftime("%Y-%m-%d %H:%M")
    command = shlex.join([".venv/bin/python", "benchmarks/recorder.py", *sys.argv[1:]])
    if args.writer_only:
        print(machine_line(load_start, started))
        print(writer_report(writer_costs(), command))
        return 0
    work = Path(tempfile.mkdtemp(prefix="vlacell-bench-recorder-"))
    modes = [*args.compressions, *([] if args.no_baseline else [NO_EPISODE])]
    record: dict[str, list[dict[str, Any]]] = {c: [] for c in modes}
    replays: dict[str, list[dict[str, Any]]] = {}
    try:
        costs = writer_costs()
        for i in range(args.runs):
            for comp in modes:  # interleaved: drift in machine load hits every mode alike
                directory = work / f"{comp}-{i}"
                directory.mkdir()
                result = record_once(comp, args.seconds, directory, work)
                record[comp].append(result)
                summary = {k: result.get(k) for k in ("lost_total", "dropped_field", "cpu_pct", "mb_per_s",
                                                          "max_queued", "received")}  # fmt: skip
                sys.stderr.write(f"run {i + 1}/{args.runs} {comp}: {json.dumps(summary)}\n")
                if i > 0:  # only the first run's files are replayed
                    shutil.rmtree(directory)
        if not args.no_replay:
            plan = [(c, "max") for c in args.compressions] + [(args.compressions[0], "1")]
            for i in range(args.replay_runs or args.runs):
                for comp, rate in plan:
                    first = record[comp][0]
                    result = replay_once(Path(first["file"]), rate, first["span_s"])
                    replays.setdefault(f"{comp}:{rate}", []).append(result)
                    sys.stderr.write(f"replay {i + 1} {comp} {rate}: {result['msgs_per_s']:.0f} msg/s, "
                                     f"x{result['x_real_time']:.2f} real time\n")  # fmt: skip
        print(report(record, replays, args, machine_line(load_start, started), command))
        print()
        print(writer_report(costs, command))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            raw = {"command": command, "record": record, "replay": replays, "writer": costs}
            args.json.write_text(json.dumps(raw, indent=2))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
