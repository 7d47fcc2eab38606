"""Benchmark of the typed Zenoh bus against LeRobot's gRPC transport and an in-process memcpy.

Run from the repository root::

    .venv/bin/python benchmarks/bus.py            # defaults: 3 rounds x 300 messages (+20 warm-up), ~4 min
    .venv/bin/python benchmarks/bus.py --quick    # smoke run (~30 s)

Two payloads: a 64-byte message (``Ping`` with a 64-byte uint8 payload on ``diag.ping``) and an observation
of 3 x 256x256x3 uint8 images + 7 float32 (``Observation`` on ``policy.observations``; the same arrays as
``grpc_baseline.camera_payload()``).

Latency is always one way, between two processes on loopback, from a ``time.monotonic_ns()`` stamp taken
just before the sender *builds* the message to a stamp in the receiver (CLOCK_MONOTONIC is system-wide on
Linux, so both processes read the same clock). ``Ping`` carries the send stamp in ``sent_monotonic_ns``;
``Observation`` has no such field, so the benchmark puts it into ``header.stamp_ns`` (``pub.header(stamp_ns=
...)``) instead of the usual epoch time. Four transports, each in its own receiver process:

- ``callback``: the typed bus with ``Bus.subscribe(topic, callback=fn)``; the stamp is the first statement of
  ``fn``, which Zenoh's delivery thread calls right after copy-out, decode and validation: the literal
  publish-to-callback latency. ``Received.received_monotonic_ns`` (taken on entry to the bus's sample
  handler, before copy-out and decode) gives the "callback entry" split.
- ``asyncio``: the typed bus with a queued subscription (``LOSSLESS``, depth 64); the stamp is taken right
  after ``await sub.get()`` returns in the consumer task: what a service's async code sees (the above plus
  the Zenoh-thread -> asyncio hop).
- ``grpc``: the baseline, ``grpc_baseline.py``: LeRobot's ``lerobot.transport`` (pickle + chunked
  client-streaming ``SendObservations``); the stamp is taken in the server handler right after unpickling.
- ``raw``: raw Zenoh, bytes only (same size and publisher QoS as the bus topic, no codec, no pydantic, no
  bridge), stamped on entry to the Zenoh callback and after ``to_bytes()``: the transport's own share.

Two regimes, both with the same counts:

- ``one_in_flight`` (back to back): the next message is sent as soon as the previous one was received. For
  Zenoh the receiver acknowledges every message (a ``Ping`` on ``diag.pong`` with ``echo_of_seq``, published
  from the callback, or from the consumer task for ``asyncio``; a small raw reply for ``raw``) and the sender
  waits for that before the next; for gRPC this is what blocking ``SendObservations`` calls back to back do.
  Caches stay warm: it shows the transports' own cost, and the message rate of this regime is the
  one-in-flight throughput.
- ``paced``: a fixed rate, 100 Hz for 64 B and 30 Hz for the observation, the rates the cell runs at. Every
  message then finds cold caches and a sleeping receiver; on small shared VMs that multiplies every step.

``--no-shared-memory`` measures the other regime: every Zenoh session has shared memory off, so every payload
goes over loopback TCP, as between hosts or containers (the spawned receivers read the choice from the
environment). By default all Zenoh sessions use ``BusSettings`` defaults apart from the loopback endpoints:
shared memory is on, so Zenoh's ``transport_optimization`` carries payloads above its threshold (3 KiB by
default) through a shared memory segment (one more copy on the sender, the receiver's ``to_bytes()`` copies
out of it); the 64 B message goes over loopback TCP. The report records Zenoh's effective
``transport/shared_memory`` setting.

Each message carries a tag in ``header.frame_id`` (the first byte of the raw payload): phase (``p`` probe,
``w`` warm-up, ``m`` measured, ``t`` throughput, ``e`` end of series), series number, and whether the
receiver must acknowledge it. A receiver process serves every series of its round for both payloads and
reports each series over a multiprocessing queue when it sees that series' end marker. Before measuring,
the sender waits for the receiver's liveliness token and probes each topic until a probe is acknowledged
(both routes exist).

Also measured: streaming throughput of the bus (the publisher sends back to back without waiting, for
``--throughput-s``; the receiver counts what arrives, first to last; gRPC's LeRobot client has one blocking
call in flight, so its throughput is its one-in-flight rate); ``np.copyto`` of the same payload bytes into
a preallocated buffer, hot (back to back) and paced (one copy per send period): the floor.

Rounds: ``--rounds`` times. A round starts all four receiver processes (fresh ones each round), then runs,
per payload and regime, the four transports one after the other, so the series compared with each other
are seconds apart; the transport order rotates per round and the regime order alternates. Tables show the
median over rounds of each round's p50 and p99; ratios are medians of per-round ratios, with their range.
Each round also records the machine's CPU busy and steal share (``/proc/stat``) and the load average.

``--breakdown`` (on by default) adds, per payload, in-process medians of build / encode / decode (and
their parts), Zenoh's ``ZBytes`` copies and the bridge hop (thread -> asyncio), each "hot" (back to back;
for the hop: one item in flight) and "paced" (one call after each pause of the send period), next to the
two-process figures of both regimes.

Raw per-series figures go to ``benchmarks/results/bus.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import platform
import queue
import shlex
import signal
import statistics
import struct
import sys
import threading
import time
import traceback
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from multiprocessing.queues import Queue as MpQueue
from multiprocessing.synchronize import Event as MpEvent
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt
import orjson
import zenoh

from vlacell.contracts.messages import CameraFrame, FrameSet, Header, Message, Observation, Ping, PixelFormat
from vlacell.contracts.messages import codec as wire_codec
from vlacell.contracts.topics import Congestion, Delivery, Priority, topic
from vlacell.core.bridge import BridgeQueue, QueueClosed
from vlacell.core.bus import Bus, Publisher, Received, Subscription
from vlacell.core.settings import BusSettings
from vlacell.tools.buscheck import free_tcp_port

HERE = Path(__file__).resolve().parent

#: set by ``--no-shared-memory`` in the parent; the spawned receivers inherit the environment
_SHM_ENV = "VLACELL_BENCH_BUS_SHARED_MEMORY"


def _settings(**fields: Any) -> BusSettings:
    """``BusSettings`` for every session of the run: loopback endpoints, no scouting, and shared memory as the
    run's regime says (on by default; ``--no-shared-memory``: every payload over loopback TCP, as between
    hosts or containers)."""
    shared_memory = os.environ.get(_SHM_ENV, "1") != "0"
    return BusSettings(multicast_scouting=False, shared_memory=shared_memory, **fields)


DEFAULT_JSON = HERE / "results" / "bus.json"
CELL = "bench"
PUB_SERVICE = "bench-pub"
SUB_SERVICE = "bench-sub"
HOST = "127.0.0.1"

SPAWN_TIMEOUT_S = 60.0
"""Bound on a child process coming up (imports, bus open, route established) and on every result wait."""
CHILD_MAX_LIFETIME_S = 300.0
"""Bound on how long a receiver process runs at all."""
JOIN_TIMEOUT_S = 10.0
"""Bound on a child process exiting after it was told to stop."""
CHILD_POLL_S = 0.5
"""How often an idle receiver process checks whether to stop (each check wakes it up)."""
PROBE_PERIOD_S = 0.02
"""Interval between probe messages while waiting for the receiver's route."""
ACK_TIMEOUT_S = 2.0
"""One in flight: how long the sender waits for an acknowledgement before it counts the message lost."""
END_PERIOD_S = 0.05
"""Interval between repeated end-of-series markers (a marker may be dropped on a ``DROP`` topic)."""
LATENCY_DEPTH = 64
INTACT_EVERY = 16
"""One in flight: CRC-check every 16th measured observation only (a CRC of 576 KiB delays the ack)."""

CAMERAS = ("camera1", "camera2", "camera3")
STATE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw")
TASK = "pick up the cube"

PROBE, WARMUP, MEASURE, THROUGHPUT, END = "p", "w", "m", "t", "e"
"""Phases, the first character of a message's tag."""

ONE, PACED = "one_in_flight", "paced"
REGIMES = (ONE, PACED)
REGIME_TITLES = {ONE: "one in flight (back to back)", PACED: "paced (64B at 100 Hz, observation at 30 Hz)"}

CALLBACK, ASYNCIO, GRPC, RAW = "callback", "asyncio", "grpc", "raw"
TRANSPORTS = (CALLBACK, ASYNCIO, GRPC, RAW)

RAW_HEAD = struct.Struct("<QIIBB")
"""Raw Zenoh payload prefix: send time (monotonic ns), seq, series, phase byte, ack flag; then filler."""
RAW_ACK = struct.Struct("<BI")
"""Raw Zenoh acknowledgement: payload index, seq."""

_ZENOH_CONGESTION = {
    Congestion.DROP: zenoh.CongestionControl.DROP,
    Congestion.BLOCK: zenoh.CongestionControl.BLOCK,
}
_ZENOH_PRIORITY = {p: getattr(zenoh.Priority, p.name) for p in Priority}


@dataclass(frozen=True)
class Case:
    """One payload: its label, message kind ("ping" or "obs"), topic and pacing."""

    label: str
    kind: str
    topic: str
    rate_hz: float


CASES = (
    Case("64B", "ping", "diag.ping", 100.0),
    Case("observation", "obs", "policy.observations", 30.0),
)
KIND_INDEX = {case.kind: i for i, case in enumerate(CASES)}


def _log(text: str) -> None:
    """Progress goes to stderr, so stdout holds the report only."""
    print(text, file=sys.stderr, flush=True)


def _grpc() -> ModuleType:
    """``benchmarks/grpc_baseline.py``, imported lazily (it pulls in gRPC and LeRobot, ~2 s)."""
    here = str(HERE)
    if here not in sys.path:
        sys.path.insert(0, here)
    import grpc_baseline

    return grpc_baseline


def _pct_us(values_ns: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(values_ns, dtype=np.float64), q)) / 1e3


def _median_us(values_ns: Sequence[float]) -> float:
    return _pct_us(values_ns, 50)


def _time_median_ns(fn: Callable[[], object], reps: int, inner: int = 1, pause_s: float = 0.0) -> float:
    """Median over ``reps`` batches of the per-call time of ``fn`` (``inner`` calls per batch), in ns.

    With ``pause_s`` > 0, each batch follows a ``time.sleep(pause_s)`` ("paced": the state a message finds
    when it comes once per send period).
    """
    samples: list[float] = []
    for _ in range(reps):
        if pause_s > 0:
            time.sleep(pause_s)
        t0 = time.perf_counter_ns()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter_ns() - t0) / inner)
    return statistics.median(samples)


def _tag(phase: str, series: int, ack: bool) -> str:
    """``header.frame_id`` of a benchmark message: phase, series number, ``a`` (acknowledge) or ``n``."""
    return f"{phase}{series}{'a' if ack else 'n'}"


def _parse_tag(tag: str) -> tuple[str, int, bool]:
    return tag[0], int(tag[1:-1]), tag[-1] == "a"


# -- messages -------------------------------------------------------------------------------------------


def _ping_payload(arrays: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.uint8]:
    payload = np.ascontiguousarray(arrays["data"], dtype=np.uint8)
    payload.flags.writeable = False
    return payload


def _obs_arrays(arrays: dict[str, npt.NDArray[Any]]) -> tuple[list[npt.NDArray[Any]], npt.NDArray[Any]]:
    images = []
    for camera in CAMERAS:
        image = np.ascontiguousarray(arrays[f"observation.images.{camera}"])
        image.flags.writeable = False
        images.append(image)
    state = np.ascontiguousarray(arrays["observation.state"], dtype=np.float32)
    state.flags.writeable = False
    return images, state


def build_observation(
    header: Header, images: Sequence[npt.NDArray[Any]], state: npt.NDArray[Any]
) -> Observation:
    """An ``Observation`` with three RGB8 camera frames, all under ``header``."""
    frames = tuple(
        CameraFrame(
            header=header,
            camera=camera,
            width_px=image.shape[1],
            height_px=image.shape[0],
            pixel_format=PixelFormat.RGB8,
            pixels=image,
        )
        for camera, image in zip(CAMERAS, images, strict=True)
    )
    return Observation(
        header=header,
        frames=FrameSet(header=header, frames=frames, complete=True),
        state_names=STATE_NAMES,
        state=state,
        task=TASK,
    )


def _build(kind: str, arrays: dict[str, npt.NDArray[Any]], header: Header) -> Message:
    """A message of ``kind`` stamped with ``header.stamp_ns`` as its send time (monotonic ns)."""
    if kind == "ping":
        payload = _ping_payload(arrays)
        return Ping(
            header=header, sent_monotonic_ns=header.stamp_ns, payload=payload, checksum=zlib.crc32(payload)
        )
    images, state = _obs_arrays(arrays)
    return build_observation(header, images, state)


def _expected_crcs(kind: str, arrays: dict[str, npt.NDArray[Any]]) -> tuple[int, ...]:
    if kind == "ping":
        return (zlib.crc32(_ping_payload(arrays)),)
    images, state = _obs_arrays(arrays)
    return (*(zlib.crc32(image) for image in images), zlib.crc32(state))


Sender = Callable[[str], tuple[int, int, int]]
"""``send(tag) -> (build_ns, put_ns, seq)``."""


def _make_sender(kind: str, pub: Publisher[Any], arrays: dict[str, npt.NDArray[Any]]) -> Sender:
    """``send(tag)``: stamp (monotonic), build, ``pub.put`` (encode + Zenoh put); returns the header's seq."""
    if kind == "ping":
        payload = _ping_payload(arrays)
        checksum = zlib.crc32(payload)

        def send_ping(tag: str) -> tuple[int, int, int]:
            t0 = time.monotonic_ns()
            header = pub.header(frame_id=tag)
            msg = Ping(header=header, sent_monotonic_ns=t0, payload=payload, checksum=checksum)
            t1 = time.monotonic_ns()
            pub.put(msg)
            return t1 - t0, time.monotonic_ns() - t1, header.seq

        return send_ping

    images, state = _obs_arrays(arrays)

    def send_obs(tag: str) -> tuple[int, int, int]:
        t0 = time.monotonic_ns()
        # Benchmark convention: header.stamp_ns carries CLOCK_MONOTONIC (see the module docstring).
        header = pub.header(stamp_ns=t0, frame_id=tag)
        msg = build_observation(header, images, state)
        t1 = time.monotonic_ns()
        pub.put(msg)
        return t1 - t0, time.monotonic_ns() - t1, header.seq

    return send_obs


def _sent_ns(msg: Any) -> int:
    return int(msg.sent_monotonic_ns) if isinstance(msg, Ping) else int(msg.header.stamp_ns)


def _intact(msg: Any, expect: tuple[int, ...]) -> bool:
    if isinstance(msg, Ping):
        return zlib.crc32(msg.payload) == msg.checksum == expect[0]
    got = (*(zlib.crc32(frame.pixels) for frame in msg.frames.frames), zlib.crc32(msg.state))
    return got == expect


class _Acks:
    """Sender side of "one in flight": the highest acknowledged seq per payload kind, and a wait for it."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._acked: dict[str, int] = {}

    def ack(self, kind: str, seq: int) -> None:
        with self._cond:
            if seq > self._acked.get(kind, -1):
                self._acked[kind] = seq
                self._cond.notify_all()

    def on_pong(self, received: Received[Any]) -> None:
        """Bus callback (Zenoh thread) of ``diag.pong``: the frame_id names the payload kind."""
        msg = received.message
        if msg.echo_of_seq is not None:
            self.ack(msg.header.frame_id, msg.echo_of_seq)

    def on_raw(self, sample: zenoh.Sample) -> None:
        """Raw Zenoh callback of the raw acknowledgement key."""
        index, seq = RAW_ACK.unpack(sample.payload.to_bytes())
        self.ack(CASES[index].kind, seq)

    def wait(self, kind: str, seq: int, timeout_s: float) -> bool:
        """Block (this thread) until ``seq`` of ``kind`` is acknowledged; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._acked.get(kind, -1) >= seq, timeout_s)


# -- child processes ------------------------------------------------------------------------------------


class _Child:
    """Context manager around one ``spawn``-ed receiver reporting ``(kind, key, value)`` tuples on a queue."""

    def __init__(self, target: Callable[..., None], args: tuple[Any, ...]) -> None:
        ctx = mp.get_context("spawn")
        self._queue: MpQueue[Any] = ctx.Queue()
        self._stop: MpEvent = ctx.Event()
        self._proc = ctx.Process(target=target, args=(*args, self._queue, self._stop), daemon=True)
        self._inbox: list[tuple[str, Any, Any]] = []

    def __enter__(self) -> _Child:
        self._proc.start()
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self._stop.set()
        try:
            self._proc.join(JOIN_TIMEOUT_S)
        finally:
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(5.0)
            self._queue.close()
            self._queue.join_thread()

    def _pull(self, timeout_s: float) -> bool:
        """Move one message from the queue to the inbox (waiting at most ``timeout_s``); raise on error."""
        try:
            item = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            if not self._proc.is_alive():
                raise RuntimeError(f"receiver process exited with code {self._proc.exitcode}") from None
            return False
        if item[0] == "error":
            raise RuntimeError(f"receiver process failed:\n{item[2]}")
        self._inbox.append(item)
        return True

    def check(self) -> None:
        """Raise if the child died or reported an error; keep whatever else it sent."""
        while self._pull(0):
            pass

    def take(self, kind: str, key: Any) -> Any:
        """The value of a waiting ``(kind, key)`` message, or None (without blocking)."""
        self.check()
        for i, (k, got_key, value) in enumerate(self._inbox):
            if k == kind and got_key == key:
                del self._inbox[i]
                return value
        return None


def _should_stop(stop_ev: MpEvent) -> bool:
    """In a child: the parent asked us to stop, or died (so we never outlive it by more than a poll)."""
    parent = mp.parent_process()
    return stop_ev.is_set() or (parent is not None and not parent.is_alive())


class _Recorder:
    """Receiver side, one per payload: records one series at a time, reports it on its end marker.

    Called on one thread only (Zenoh's delivery thread for ``callback``, the loop thread for ``asyncio``),
    with ``now`` = the receive stamp taken first thing by the caller. ``ack(seq)`` answers messages whose tag
    asks for it, after the bookkeeping.
    """

    def __init__(
        self,
        kind: str,
        expect: tuple[int, ...],
        result_q: MpQueue[Any],
        ack: Callable[[int], None],
    ) -> None:
        self.kind = kind
        self._expect = expect
        self._result_q = result_q
        self._ack = ack
        self._reported: set[int] = set()
        self._reset()

    def _reset(self) -> None:
        self.latencies: list[int] = []
        self.entry: list[int] = []
        self.checked = self.intact = 0
        self.count = self.first_ns = self.last_ns = 0

    def on_message(self, now: int, received: Received[Any]) -> None:
        msg = received.message
        phase, series, ack = _parse_tag(msg.header.frame_id)
        if phase == MEASURE:
            sent = _sent_ns(msg)
            self.latencies.append(now - sent)
            self.entry.append(received.received_monotonic_ns - sent)
            if not ack or self.kind == "ping" or len(self.latencies) % INTACT_EVERY == 1:
                self.checked += 1
                self.intact += _intact(msg, self._expect)
        elif phase == THROUGHPUT:
            if self.count == 0:
                self.first_ns = now
            self.last_ns = now
            self.count += 1
        elif phase == END and series not in self._reported:
            self._reported.add(series)
            result = {
                "latencies_ns": self.latencies,
                "entry_ns": self.entry,
                "checked": self.checked,
                "intact": self.intact,
                "count": self.count,
                "first_ns": self.first_ns,
                "last_ns": self.last_ns,
            }
            self._result_q.put(("result", (self.kind, series), result))
            self._reset()
        if ack:
            self._ack(msg.header.seq)


def _bus_sub_main(
    endpoint: str,
    cell: str,
    mode: str,
    expects: dict[str, tuple[int, ...]],
    result_q: MpQueue[Any],
    stop_ev: MpEvent,
) -> None:
    """Typed-bus receiver process (``mode`` callback or asyncio): its own bus and asyncio loop."""
    try:
        asyncio.run(_bus_sub(endpoint, cell, mode, expects, result_q, stop_ev))
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
        result_q.put(("error", None, traceback.format_exc()))


async def _bus_sub(
    endpoint: str,
    cell: str,
    mode: str,
    expects: dict[str, tuple[int, ...]],
    result_q: MpQueue[Any],
    stop_ev: MpEvent,
) -> None:
    bus = Bus(_settings(connect=(endpoint,)), cell=cell, service=SUB_SERVICE)
    await bus.open()
    tasks: list[asyncio.Task[None]] = []
    try:
        pong = bus.publisher(topic("diag.pong"))
        empty = np.zeros(1, dtype=np.uint8)
        empty.flags.writeable = False
        empty_crc = zlib.crc32(empty)
        for case in CASES:

            def ack(seq: int, kind: str = case.kind) -> None:
                pong.put(
                    Ping(
                        header=pong.header(frame_id=kind),
                        sent_monotonic_ns=time.monotonic_ns(),
                        payload=empty,
                        checksum=empty_crc,
                        echo_of_seq=seq,
                    )
                )

            recorder = _Recorder(case.kind, expects[case.kind], result_q, ack)
            if mode == CALLBACK:

                def on_message(received: Received[Any], recorder: _Recorder = recorder) -> None:
                    now = time.monotonic_ns()  # publish-to-callback: the first thing the callback does
                    try:
                        recorder.on_message(now, received)
                    except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
                        result_q.put(("error", None, traceback.format_exc()))

                bus.subscribe(topic(case.topic), delivery=Delivery.LOSSLESS, callback=on_message)
            else:
                sub = bus.subscribe(topic(case.topic), delivery=Delivery.LOSSLESS, depth=LATENCY_DEPTH)
                tasks.append(asyncio.create_task(_consume(sub, recorder)))
        deadline = time.monotonic() + CHILD_MAX_LIFETIME_S
        while not _should_stop(stop_ev) and time.monotonic() < deadline:
            for task in tasks:
                if task.done():
                    task.result()  # raises the consumer's exception
            await asyncio.sleep(CHILD_POLL_S)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await bus.close()


async def _consume(sub: Subscription[Any], recorder: _Recorder) -> None:
    """The consumer task: ``await sub.get()``, read the clock at once, then bookkeeping."""
    while True:
        received = await sub.get()
        now = time.monotonic_ns()
        recorder.on_message(now, received)


def _raw_sub_main(endpoint: str, base: str, result_q: MpQueue[Any], stop_ev: MpEvent) -> None:
    """Raw Zenoh receiver process: bytes only, stamped on callback entry and after ``to_bytes()``."""
    try:
        session = zenoh.open(_settings(connect=(endpoint,)).zenoh_config())
        try:
            ack_pub = session.declare_publisher(
                f"{base}/ack", congestion_control=zenoh.CongestionControl.BLOCK, express=True
            )
            subs = []
            for index, case in enumerate(CASES):
                state: dict[str, Any] = {"entry": [], "copied": [], "reported": set()}

                def on_sample(
                    sample: zenoh.Sample, index: int = index, kind: str = case.kind, state: Any = state
                ) -> None:
                    t_entry = time.monotonic_ns()
                    try:
                        data = sample.payload.to_bytes()
                        t_copied = time.monotonic_ns()
                        sent, seq, series, phase, ack = RAW_HEAD.unpack_from(data)
                        if phase == ord(MEASURE):
                            state["entry"].append(t_entry - sent)
                            state["copied"].append(t_copied - sent)
                        elif phase == ord(END) and series not in state["reported"]:
                            state["reported"].add(series)
                            result = {"entry_ns": state["entry"], "copied_ns": state["copied"]}
                            result_q.put(("result", (kind, series), result))
                            state["entry"], state["copied"] = [], []
                        if ack:
                            ack_pub.put(RAW_ACK.pack(index, seq))
                    except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
                        result_q.put(("error", None, traceback.format_exc()))

                subs.append(session.declare_subscriber(f"{base}/{case.kind}", on_sample))
            deadline = time.monotonic() + CHILD_MAX_LIFETIME_S
            while not _should_stop(stop_ev) and time.monotonic() < deadline:
                stop_ev.wait(CHILD_POLL_S)
            for sub in subs:
                sub.undeclare()  # type: ignore[no-untyped-call]
            ack_pub.undeclare()  # type: ignore[no-untyped-call]
        finally:
            session.close()  # type: ignore[no-untyped-call]
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
        result_q.put(("error", None, traceback.format_exc()))


# -- sender side -------------------------------------------------------------------------------------------


def _summary(latencies: Sequence[int]) -> dict[str, float]:
    if not latencies:
        return {"n": 0, "p50_us": float("nan"), "p99_us": float("nan")}
    return {
        "n": len(latencies),
        "p50_us": _pct_us(latencies, 50),
        "p99_us": _pct_us(latencies, 99),
        "mean_us": float(np.mean(latencies)) / 1e3,
        "min_us": min(latencies) / 1e3,
        "max_us": max(latencies) / 1e3,
    }


async def _wait_for_subscriber(bus: Bus, child: _Child) -> None:
    """The receiver's liveliness token (bounded, checking the child is alive)."""
    deadline = time.monotonic() + SPAWN_TIMEOUT_S
    while True:
        try:
            await bus.wait_for_service(SUB_SERVICE, timeout_s=0.5)
            return
        except TimeoutError:
            child.check()  # raises if the child died or reported an error
            if time.monotonic() > deadline:
                raise TimeoutError(f"{SUB_SERVICE} not alive within {SPAWN_TIMEOUT_S} s") from None


def _probe(kind: str, send: Sender, acks: _Acks, child: _Child) -> None:
    """Send acknowledged probes until one is answered: both routes (message and ack) exist."""
    deadline = time.monotonic() + SPAWN_TIMEOUT_S
    while True:
        _, _, seq = send(_tag(PROBE, 0, True))
        if acks.wait(kind, seq, PROBE_PERIOD_S):
            return
        child.check()
        if time.monotonic() > deadline:
            raise TimeoutError(f"no probe of {kind} was acknowledged within {SPAWN_TIMEOUT_S} s")


def _finish_series(kind: str, series: int, send: Callable[[str], object], child: _Child) -> Any:
    """Send the series' end marker (repeatedly: it may be dropped) until the receiver reports the series.

    Blocking, like the acknowledgement waits: the sender's loop has nothing else to do meanwhile.
    """
    deadline = time.monotonic() + SPAWN_TIMEOUT_S
    while True:
        send(_tag(END, series, False))
        t_next = time.monotonic() + END_PERIOD_S
        while time.monotonic() < t_next:
            time.sleep(0.005)
            result = child.take("result", (kind, series))
            if result is not None:
                return result
        if time.monotonic() > deadline:
            raise TimeoutError(f"the receiver never reported series {series} of {kind}")


async def _bus_series(
    case: Case,
    regime: str,
    series: int,
    send: Sender,
    acks: _Acks,
    child: _Child,
    n: int,
    warmup: int,
) -> dict[str, Any]:
    """One latency series over the typed bus, paced or one in flight."""
    one = regime == ONE
    build_ns: list[int] = []
    put_ns: list[int] = []
    lost = 0
    period_ns = int(1e9 / case.rate_hz)
    next_ns = time.monotonic_ns()
    first_ns = 0
    for i in range(warmup + n):
        if not one:
            delay_ns = next_ns - time.monotonic_ns()
            if delay_ns > 0:
                await asyncio.sleep(delay_ns / 1e9)
            next_ns += period_ns
        if i == warmup:
            first_ns = time.monotonic_ns()
        build, put, seq = send(_tag(MEASURE if i >= warmup else WARMUP, series, one))
        if i >= warmup:
            build_ns.append(build)
            put_ns.append(put)
        if one and not acks.wait(case.kind, seq, ACK_TIMEOUT_S):
            lost += 1
            child.check()
    elapsed_ns = time.monotonic_ns() - first_ns
    result = _finish_series(case.kind, series, send, child)
    latencies = result["latencies_ns"]
    return {
        **_summary(latencies),
        "sent": n,
        "unacknowledged": lost,
        "rate_per_s": n / (elapsed_ns / 1e9),
        "entry_p50_us": _pct_us(result["entry_ns"], 50) if latencies else float("nan"),
        "entry_p99_us": _pct_us(result["entry_ns"], 99) if latencies else float("nan"),
        "sender_build_p50_us": _median_us(build_ns),
        "sender_put_p50_us": _median_us(put_ns),
        "checked": result["checked"],
        "intact": result["intact"],
        "latencies_ns": latencies,
    }


async def _bus_stream(
    case: Case, series: int, send: Sender, child: _Child, duration_s: float
) -> dict[str, Any]:
    """Streaming throughput: back-to-back publishing (no acks) for ``duration_s``; the receiver counts."""
    for _ in range(20):
        send(_tag(WARMUP, series, False))
    sent = 0
    start_ns = now_ns = time.monotonic_ns()
    end_ns = start_ns + int(duration_s * 1e9)
    while now_ns < end_ns:  # back to back, one message at a time, on the loop thread
        send(_tag(THROUGHPUT, series, False))
        sent += 1
        now_ns = time.monotonic_ns()
    send_s = (now_ns - start_ns) / 1e9
    result = _finish_series(case.kind, series, send, child)
    count = result["count"]
    span_s = (result["last_ns"] - result["first_ns"]) / 1e9
    return {
        "sent": sent,
        "send_s": send_s,
        "sent_per_s": sent / send_s,
        "delivered": count,
        "delivered_per_s": (count - 1) / span_s if count > 1 and span_s > 0 else 0.0,
    }


class _BusEndpoint:
    """Sender side of one typed-bus receiver process (``callback`` or ``asyncio`` mode), for a whole round.

    Each mode gets its own cell (key expressions and liveliness), its own sender session and its own
    loopback port, so the receivers of one round never see each other's messages.
    """

    def __init__(self, mode: str, arrays: dict[str, dict[str, npt.NDArray[Any]]]) -> None:
        self.mode = mode
        self._arrays = arrays
        self._cell = f"{CELL}-{mode}"
        self._endpoint = f"tcp/{HOST}:{free_tcp_port()}"
        self._bus = Bus(
            _settings(listen=(self._endpoint,)),
            cell=self._cell,
            service=PUB_SERVICE,
        )
        self._acks = _Acks()
        self._stack = contextlib.ExitStack()
        self._child: _Child | None = None
        self._senders: dict[str, Sender] = {}
        self._series = 0

    async def __aenter__(self) -> _BusEndpoint:
        await self._bus.open()
        try:
            self._bus.subscribe(topic("diag.pong"), delivery=Delivery.LOSSLESS, callback=self._acks.on_pong)
            expects = {case.kind: _expected_crcs(case.kind, self._arrays[case.label]) for case in CASES}
            self._child = self._stack.enter_context(
                _Child(_bus_sub_main, (self._endpoint, self._cell, self.mode, expects))
            )
            for case in CASES:
                pub = self._bus.publisher(topic(case.topic))
                self._senders[case.label] = _make_sender(case.kind, pub, self._arrays[case.label])
            await _wait_for_subscriber(self._bus, self._child)
            for case in CASES:
                _probe(case.kind, self._senders[case.label], self._acks, self._child)
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            self._stack.close()
        finally:
            await self._bus.close()

    async def series(self, case: Case, regime: str, n: int, warmup: int) -> dict[str, Any]:
        assert self._child is not None
        self._series += 1
        return await _bus_series(
            case, regime, self._series, self._senders[case.label], self._acks, self._child, n, warmup
        )

    async def stream(self, case: Case, duration_s: float) -> dict[str, Any]:
        assert self._child is not None
        self._series += 1
        return await _bus_stream(case, self._series, self._senders[case.label], self._child, duration_s)


class _RawEndpoint:
    """Sender side of the raw Zenoh receiver process: bytes of the bus's wire size, the topic's QoS."""

    def __init__(self, wire_bytes: dict[str, int]) -> None:
        self._wire_bytes = wire_bytes
        self._endpoint = f"tcp/{HOST}:{free_tcp_port()}"
        self._base = f"vlacell/{CELL}-raw/bench/raw"
        self._acks = _Acks()
        self._stack = contextlib.ExitStack()
        self._session: Any = None
        self._child: _Child | None = None
        self._senders: dict[str, Sender] = {}
        self._series = 0

    def __enter__(self) -> _RawEndpoint:
        self._session = zenoh.open(_settings(listen=(self._endpoint,)).zenoh_config())
        try:
            self._session.declare_subscriber(f"{self._base}/ack", self._acks.on_raw)
            for case in CASES:
                self._senders[case.label] = self._make_sender(case)
            self._child = self._stack.enter_context(_Child(_raw_sub_main, (self._endpoint, self._base)))
            for case in CASES:
                _probe(case.kind, self._senders[case.label], self._acks, self._child)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            self._stack.close()
        finally:
            self._session.close()

    def _make_sender(self, case: Case) -> Sender:
        qos = topic(case.topic).qos
        zpub = self._session.declare_publisher(
            f"{self._base}/{case.kind}",
            congestion_control=_ZENOH_CONGESTION[qos.congestion],
            priority=_ZENOH_PRIORITY[qos.priority],
            express=qos.express,
        )
        buf = bytearray(
            np.random.default_rng(2).integers(0, 256, self._wire_bytes[case.label], dtype=np.uint8).tobytes()
        )
        counter = [0]

        def send(tag: str) -> tuple[int, int, int]:
            phase, series, ack = _parse_tag(tag)
            seq = counter[0]
            counter[0] += 1
            RAW_HEAD.pack_into(buf, 0, time.monotonic_ns(), seq, series, ord(phase), ack)
            zpub.put(buf)
            return 0, 0, seq

        return send

    def series(self, case: Case, regime: str, n: int, warmup: int) -> dict[str, Any]:
        assert self._child is not None
        self._series += 1
        send = self._senders[case.label]
        one = regime == ONE
        period_ns = int(1e9 / case.rate_hz)
        next_ns = time.monotonic_ns()
        lost = 0
        for i in range(warmup + n):
            if not one:
                delay_ns = next_ns - time.monotonic_ns()
                if delay_ns > 0:
                    time.sleep(delay_ns / 1e9)
                next_ns += period_ns
            _, _, seq = send(_tag(MEASURE if i >= warmup else WARMUP, self._series, one))
            if one and not self._acks.wait(case.kind, seq, ACK_TIMEOUT_S):
                lost += 1
                self._child.check()
        result = _finish_series(case.kind, self._series, send, self._child)
        return {
            **_summary(result["entry_ns"]),
            "sent": n,
            "unacknowledged": lost,
            "copied_p50_us": _pct_us(result["copied_ns"], 50),
            "copied_p99_us": _pct_us(result["copied_ns"], 99),
        }


def _grpc_series(
    baseline: Any, case: Case, regime: str, arrays: dict[str, npt.NDArray[Any]], n: int, warmup: int
) -> dict[str, Any]:
    rate = case.rate_hz if regime == PACED else None
    result = baseline.latency(arrays, n, warmup=warmup, rate_hz=rate)
    latencies = list(result.latencies_ns)
    return {
        **_summary(latencies),
        "sent": n,
        "rate_per_s": result.rate_per_s,
        "wire_bytes": result.payload_bytes,
        "latencies_ns": latencies,
    }


async def _round(
    index: int,
    grpc: ModuleType,
    arrays: dict[str, dict[str, npt.NDArray[Any]]],
    wire_bytes: dict[str, int],
    n: int,
    warmup: int,
    stream_s: float,
) -> dict[str, Any]:
    """One round: every receiver process up at once, then per payload and regime all four transports in
    a row (rotating order), so the figures compared with each other are taken minutes apart at most."""
    order = TRANSPORTS[index % len(TRANSPORTS) :] + TRANSPORTS[: index % len(TRANSPORTS)]
    regimes = REGIMES if index % 2 == 0 else REGIMES[::-1]
    results: dict[str, dict[str, dict[str, Any]]] = {
        t: {case.label: {} for case in CASES} for t in TRANSPORTS
    }
    async with contextlib.AsyncExitStack() as stack:
        _log(f"round {index + 1}: starting the receivers")
        bus_eps = {
            mode: await stack.enter_async_context(_BusEndpoint(mode, arrays)) for mode in (CALLBACK, ASYNCIO)
        }
        raw_ep = stack.enter_context(_RawEndpoint(wire_bytes))
        baseline = stack.enter_context(grpc.GrpcBaseline())
        for case in CASES:
            for regime in regimes:
                _log(f"round {index + 1}: {case.label}, {regime}, {n} msgs each: {', '.join(order)}")
                for t in order:
                    if t == GRPC:
                        res = _grpc_series(baseline, case, regime, arrays[case.label], n, warmup)
                    elif t == RAW:
                        res = raw_ep.series(case, regime, n, warmup)
                    else:
                        res = await bus_eps[t].series(case, regime, n, warmup)
                    results[t][case.label][regime] = res
        if stream_s > 0:
            _log(f"round {index + 1}: streaming throughput, {stream_s:.1f} s each")
            for case in CASES:
                for mode in (CALLBACK, ASYNCIO):
                    results[mode][case.label]["stream"] = await bus_eps[mode].stream(case, stream_s)
    return {"order": list(order), "regimes": list(regimes), "results": results}


def _round_budget_s(n: int, warmup: int, stream_s: float) -> float:
    paced = sum((n + warmup) / case.rate_hz for case in CASES) * len(TRANSPORTS)
    return paced + 2 * len(CASES) * (stream_s + 1.0) + 40.0 + 6 * SPAWN_TIMEOUT_S


# -- in-process measurements ------------------------------------------------------------------------------


def memcpy_us(nbytes: int, pause_s: float = 0.0, reps: int = 0) -> float:
    """Median time of one ``np.copyto`` of ``nbytes`` into a preallocated buffer, in microseconds.

    Hot (``pause_s`` = 0): back to back, batches of 1000 copies for small sizes. Paced: one copy after each
    pause of ``pause_s``.
    """
    src = np.random.default_rng(1).integers(0, 256, nbytes, dtype=np.uint8)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    if pause_s > 0:
        return _time_median_ns(lambda: np.copyto(dst, src), reps=reps or 30, pause_s=pause_s) / 1e3
    if nbytes <= 65536:
        return _time_median_ns(lambda: np.copyto(dst, src), reps=reps or 300, inner=1000) / 1e3
    return _time_median_ns(lambda: np.copyto(dst, src), reps=reps or 3000) / 1e3


async def _bridge_hop(n: int, pause_s: float) -> list[int]:
    """The Zenoh-thread -> asyncio hop alone: a thread puts its clock, the consumer task reads it.

    ``pause_s`` > 0: one put per ``pause_s``. ``pause_s`` = 0: one item in flight, the thread puts the next
    as soon as the task has taken the previous one.
    """
    q: BridgeQueue[int] = BridgeQueue(asyncio.get_running_loop(), Delivery.LOSSLESS, depth=64)
    taken = threading.Semaphore(0)
    warmup = 5

    def producer() -> None:
        for _ in range(warmup + n):
            if pause_s > 0:
                time.sleep(pause_s)
            q.put(time.monotonic_ns())
            if pause_s <= 0 and not taken.acquire(timeout=ACK_TIMEOUT_S):
                break
        q.close()

    thread = threading.Thread(target=producer, name="bridge-producer", daemon=True)
    thread.start()
    hops: list[int] = []
    try:
        while True:
            try:
                stamp = await q.get()
            except QueueClosed:
                break
            hops.append(time.monotonic_ns() - stamp)
            taken.release()
    finally:
        q.close()
        await asyncio.to_thread(thread.join, 5.0)
    return hops[warmup:]


def _codec_parts(
    kind: str, arrays: dict[str, npt.NDArray[Any]], reps: int, pause_s: float = 0.0
) -> dict[str, float]:
    """In-process medians (us) of each step the typed path adds, for one message of ``kind``."""
    cls: type[Message] = Ping if kind == "ping" else Observation
    header = Header(stamp_ns=time.monotonic_ns(), seq=1, source=PUB_SERVICE, frame_id=_tag(MEASURE, 1, False))
    msg = _build(kind, arrays, header)
    payload = wire_codec.encode(msg)
    zbytes = zenoh.ZBytes(payload)

    def timed(fn: Callable[[], object]) -> float:
        return _time_median_ns(fn, reps, pause_s=pause_s) / 1e3

    parts = {
        "build_us": timed(lambda: _build(kind, arrays, header)),
        "encode_us": timed(lambda: wire_codec.encode(msg)),
        "zbytes_in_us": timed(lambda: zenoh.ZBytes(payload)),
        "zbytes_out_us": timed(zbytes.to_bytes),
        "decode_us": timed(lambda: wire_codec.decode_as(cls, payload)),
        "receive_us": timed(lambda: wire_codec.decode_as(cls, zbytes.to_bytes())),
    }
    # Splits of encode and decode; they reach into the codec's internals, so skip them if those change.
    try:
        blobs: list[memoryview] = []
        body_out = wire_codec._dump(msg, blobs)
        table_out: list[list[int]] = []
        offset = 0
        for blob in blobs:
            offset = wire_codec._align(offset)
            table_out.append([offset, blob.nbytes])
            offset += blob.nbytes
        doc_out = {"blobs": table_out, "body": body_out}
        head_out = orjson.dumps(doc_out)  # as the codec does
        pieces: list[bytes | memoryview] = [head_out, *blobs]
        parts["encode_walk_us"] = timed(lambda: wire_codec._dump(msg, []))
        parts["encode_json_us"] = timed(lambda: orjson.dumps(doc_out))
        parts["encode_join_us"] = timed(lambda: b"".join(pieces))
        buf = memoryview(payload).cast("B")
        prefix = wire_codec._PREFIX
        _, length = prefix.unpack_from(buf)
        head = buf[prefix.size : prefix.size + length]
        doc = orjson.loads(head)
        section = wire_codec._align(prefix.size + length)
        table = [(section + offset, nbytes) for offset, nbytes in doc["blobs"]]
        body = wire_codec._load(doc["body"], buf, table)
        parts["decode_json_us"] = timed(lambda: orjson.loads(head))
        parts["decode_walk_us"] = timed(lambda: wire_codec._load(doc["body"], buf, table))
        parts["decode_validate_us"] = timed(lambda: cls.model_validate(body))
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        _log(f"codec split skipped: {exc!r}")
    return parts


# -- orchestration -----------------------------------------------------------------------------------------


def _run_async(coro: Any, timeout_s: float) -> Any:
    async def bounded() -> Any:
        return await asyncio.wait_for(coro, timeout_s)

    return asyncio.run(bounded())


def _versions() -> dict[str, str]:
    out: dict[str, str] = {}
    for dist in ("eclipse-zenoh", "grpcio", "lerobot", "numpy", "pydantic", "pydantic-core"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "?"
    return out


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def _cpu_times() -> list[int]:
    """The machine's aggregate CPU counters from ``/proc/stat`` (user nice system idle iowait irq softirq
    steal), in clock ticks; empty where unavailable."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return []
    return [int(x) for x in fields[1:9]]


def _cpu_share(before: list[int], after: list[int]) -> dict[str, float]:
    """Busy and steal time between two :func:`_cpu_times` readings, as % of all CPU time (all cores)."""
    if len(before) != 8 or len(after) != 8:
        return {}
    d = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(d) or 1
    return {
        "busy_pct": round(100 * (total - d[3] - d[4]) / total, 1),
        "steal_pct": round(100 * d[7] / total, 1),
    }


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")


def _med(values: Sequence[float]) -> float:
    values = [v for v in values if v == v]  # drop NaN (a series that delivered nothing)
    return statistics.median(values) if values else float("nan")


def _summarise(
    rounds: list[dict[str, Any]], case: Case, regime: str, memcpy: dict[str, float]
) -> dict[str, Any]:
    """Medians over rounds for one payload and regime (see the module docstring)."""
    per = {t: [r["results"][t][case.label][regime] for r in rounds] for t in TRANSPORTS}
    s: dict[str, Any] = {}
    for t in TRANSPORTS:
        s[t] = {
            "p50_us": _med([x["p50_us"] for x in per[t]]),
            "p99_us": _med([x["p99_us"] for x in per[t]]),
            "received": sum(x["n"] for x in per[t]),
            "sent": sum(x["sent"] for x in per[t]),
        }
    for t in (CALLBACK, ASYNCIO):
        s[t]["entry_p50_us"] = _med([x["entry_p50_us"] for x in per[t]])
        s[t]["sender_build_p50_us"] = _med([x["sender_build_p50_us"] for x in per[t]])
        s[t]["sender_put_p50_us"] = _med([x["sender_put_p50_us"] for x in per[t]])
        s[t]["checked"] = sum(x["checked"] for x in per[t])
        s[t]["intact"] = sum(x["intact"] for x in per[t])
    s[RAW]["copied_p50_us"] = _med([x["copied_p50_us"] for x in per[RAW]])
    for t in (CALLBACK, ASYNCIO, GRPC):
        s[t]["rate_per_s"] = _med([x["rate_per_s"] for x in per[t]])
    for t in (CALLBACK, ASYNCIO):
        ratios = [_ratio(g["p50_us"], z["p50_us"]) for g, z in zip(per[GRPC], per[t], strict=True)]
        s[f"grpc_over_{t}"] = _med(ratios)
        s[f"grpc_over_{t}_rounds"] = ratios
    s["callback_over_memcpy_hot"] = _ratio(s[CALLBACK]["p50_us"], memcpy["hot"])
    s["callback_over_memcpy_paced"] = _ratio(s[CALLBACK]["p50_us"], memcpy["paced"])
    return s


def _targets(summary: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for regime in REGIMES:
        s = summary[regime]
        out += [
            {
                "regime": regime,
                "name": "observation: gRPC p50 / Zenoh publish-to-callback p50",
                "value": s["grpc_over_callback"],
                "range": s["grpc_over_callback_rounds"],
                "want": ">= 5x",
                "met": s["grpc_over_callback"] >= 5.0,
            },
            {
                "regime": regime,
                "name": "observation: Zenoh publish-to-callback p50 / in-process memcpy (hot)",
                "value": s["callback_over_memcpy_hot"],
                "want": "<= 10x",
                "met": s["callback_over_memcpy_hot"] <= 10.0,
            },
        ]
    out.append(
        {
            "regime": PACED,
            "name": "observation: Zenoh publish-to-callback p50 / memcpy paced (like for like, informational)",
            "value": summary[PACED]["callback_over_memcpy_paced"],
            "want": "<= 10x",
            "met": summary[PACED]["callback_over_memcpy_paced"] <= 10.0,
        }
    )
    return out


def _exit_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM unwinds like Ctrl-C, so every child process is stopped and every session closed."""
    raise SystemExit(128 + signum)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--rounds", type=int, default=None, help="rounds (default 3; --quick 1)")
    parser.add_argument(
        "--count", type=int, default=None, help="measured messages per series (default 300; --quick 50)"
    )
    parser.add_argument(
        "--throughput-s",
        type=float,
        default=None,
        help="seconds of streaming per payload, receiver mode and round (default 1.5; --quick 0.5; 0: off)",
    )
    parser.add_argument("--quick", action="store_true", help="smoke run: 1 round, 50 messages per series")
    parser.add_argument(
        "--breakdown",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="in-process codec timings and the bridge hop, hot and paced (default on)",
    )
    parser.add_argument(
        "--shared-memory",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Zenoh shared memory between the processes (default on; off: every payload over loopback TCP)",
    )
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON, help="where to write the raw figures")
    args = parser.parse_args(argv)
    os.environ[_SHM_ENV] = "1" if args.shared_memory else "0"  # before any session or receiver starts
    rounds = args.rounds if args.rounds is not None else (1 if args.quick else 3)
    count = args.count if args.count is not None else (50 if args.quick else 300)
    stream_s = args.throughput_s if args.throughput_s is not None else (0.5 if args.quick else 1.5)
    warmup = 5 if args.quick else 20
    if rounds < 1 or count < 1 or stream_s < 0:
        parser.error("--rounds and --count must be >= 1, --throughput-s >= 0")

    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    started = time.monotonic()
    grpc = _grpc()
    arrays = {"64B": grpc.tiny_payload(), "observation": grpc.camera_payload()}
    header = Header(stamp_ns=1, seq=0, source=PUB_SERVICE, frame_id=_tag(MEASURE, 1, False))
    wire_bytes = {
        case.label: len(wire_codec.encode(_build(case.kind, arrays[case.label], header))) for case in CASES
    }
    report: dict[str, Any] = {
        "command": shlex.join(sys.orig_argv),
        "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "machine": {
            "platform": platform.platform(),
            "cpu": _cpu_model(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "versions": _versions(),
            "loadavg_at_start": list(os.getloadavg()),
            "zenoh_shared_memory": json.loads(_settings().zenoh_config().get_json("transport/shared_memory")),
        },
        "settings": {"rounds": rounds, "count": count, "warmup": warmup, "throughput_s": stream_s},
        "clock": "time.monotonic_ns() in both processes; Observation carries it in header.stamp_ns",
        "rounds": [],
    }

    for r in range(rounds):
        t_round = time.monotonic()
        cpu0 = _cpu_times()
        entry: dict[str, Any] = {
            "round": r + 1,
            **_run_async(
                _round(r, grpc, arrays, wire_bytes, count, warmup, stream_s),
                _round_budget_s(count, warmup, stream_s),
            ),
        }
        entry["wall_s"] = time.monotonic() - t_round
        entry["cpu"] = _cpu_share(cpu0, _cpu_times())
        entry["loadavg_after"] = list(os.getloadavg())
        report["rounds"].append(entry)
        res = entry["results"]
        for case in CASES:
            _log(
                f"  {case.label}: "
                + "; ".join(
                    f"{regime}: cb {res[CALLBACK][case.label][regime]['p50_us']:.0f} / "
                    f"asyncio {res[ASYNCIO][case.label][regime]['p50_us']:.0f} / "
                    f"grpc {res[GRPC][case.label][regime]['p50_us']:.0f} / "
                    f"raw {res[RAW][case.label][regime]['p50_us']:.0f} us"
                    for regime in REGIMES
                )
            )
        _log(f"  {entry['wall_s']:.0f} s, cpu {entry['cpu']}, load {entry['loadavg_after']}")

    report["payloads"] = {}
    for case in CASES:
        _log(f"memcpy: {case.label}")
        nbytes = sum(a.nbytes for a in arrays[case.label].values())
        memcpy = {"bytes": nbytes, "hot": memcpy_us(nbytes), "paced": memcpy_us(nbytes, 1 / case.rate_hz, 30)}
        grpc_bytes = report["rounds"][0]["results"][GRPC][case.label][REGIMES[0]]["wire_bytes"]
        p: dict[str, Any] = {
            "zenoh_wire_bytes": wire_bytes[case.label],
            "grpc_wire_bytes": grpc_bytes,
            "memcpy_us": memcpy,
            "summary": {regime: _summarise(report["rounds"], case, regime, memcpy) for regime in REGIMES},
        }
        if stream_s > 0:
            stream = {}
            for t in (CALLBACK, ASYNCIO):
                runs = [r["results"][t][case.label]["stream"] for r in report["rounds"]]
                stream[t] = {
                    "delivered_per_s": _med([x["delivered_per_s"] for x in runs]),
                    "sent_per_s": _med([x["sent_per_s"] for x in runs]),
                    "delivered": sum(x["delivered"] for x in runs),
                    "sent": sum(x["sent"] for x in runs),
                }
            stream[GRPC] = {"delivered_per_s": p["summary"][ONE][GRPC]["rate_per_s"]}
            p["stream"] = stream
        report["payloads"][case.label] = p
    report["targets"] = _targets(report["payloads"]["observation"]["summary"])

    if args.breakdown:
        report["breakdown"] = _breakdown(report, arrays, args.quick)

    report["wall_s"] = time.monotonic() - started
    report["json"] = str(args.json)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=1) + "\n")
    print(_render(report), flush=True)
    return 0


def _breakdown(
    report: dict[str, Any], arrays: dict[str, dict[str, npt.NDArray[Any]]], quick: bool
) -> dict[str, dict[str, dict[str, float]]]:
    """Where the time goes, per payload: ``{"hot": {...}, "paced": {...}}`` medians in microseconds.

    "hot" holds the in-process steps back to back and the two-process figures of the one-in-flight regime;
    "paced" the in-process steps one per send period and the two-process figures of the paced regime.
    """
    hot_reps = 100 if quick else 300
    paced_reps = 10 if quick else 30
    out: dict[str, dict[str, dict[str, float]]] = {}
    for case in CASES:
        p = report["payloads"][case.label]
        period_s = 1 / case.rate_hz
        _log(
            f"breakdown: {case.label}: codec in-process (hot, then paced at {case.rate_hz:.0f} Hz), bridge hop"
        )
        temps = {
            "hot": _codec_parts(case.kind, arrays[case.label], hot_reps),
            "paced": _codec_parts(case.kind, arrays[case.label], paced_reps, pause_s=period_s),
        }
        hops = {
            "hot": _run_async(_bridge_hop(hot_reps, 0.0), 60.0),
            "paced": _run_async(_bridge_hop(2 * paced_reps, period_s), 60.0 + 2 * paced_reps * period_s),
        }
        for temp, regime in (("hot", ONE), ("paced", PACED)):
            s = p["summary"][regime]
            d = temps[temp]
            d.update(
                {
                    "memcpy_us": p["memcpy_us"][temp],
                    "bridge_hop_us": _median_us(hops[temp]),
                    "sender_build_us": s[CALLBACK]["sender_build_p50_us"],
                    "sender_put_us": s[CALLBACK]["sender_put_p50_us"],
                    "raw_entry_us": s[RAW]["p50_us"],
                    "raw_copied_us": s[RAW]["copied_p50_us"],
                    "bus_entry_us": s[CALLBACK]["entry_p50_us"],
                    "bus_callback_us": s[CALLBACK]["p50_us"],
                    "bus_asyncio_entry_us": s[ASYNCIO]["entry_p50_us"],
                    "bus_asyncio_us": s[ASYNCIO]["p50_us"],
                    "derived_sender_us": s[CALLBACK]["entry_p50_us"] - s[RAW]["p50_us"],
                    "derived_receiver_us": s[CALLBACK]["p50_us"] - s[CALLBACK]["entry_p50_us"],
                    "derived_hop_us": s[ASYNCIO]["p50_us"] - s[ASYNCIO]["entry_p50_us"],
                }
            )
            d["sum_of_parts_us"] = sum(
                d[k] for k in ("build_us", "encode_us", "raw_entry_us", "zbytes_out_us", "decode_us")
            )
        out[case.label] = temps
    return out


# -- report --------------------------------------------------------------------------------------------------


def _fmt(x: float, digits: int = 0) -> str:
    return f"{x:,.{digits}f}"


def _spread(values: Sequence[float]) -> str:
    return f"{min(values):.2f}-{max(values):.2f}" if len(values) > 1 else f"{values[0]:.2f}"


def _pp(s: dict[str, Any]) -> str:
    return f"{s['p50_us']:.0f} / {s['p99_us']:.0f}"


BREAKDOWN_ROWS = (
    ("memcpy of the payload bytes (`np.copyto`)", "in-process", "memcpy_us"),
    ("build message (pydantic construction)", "in-process", "build_us"),
    ("encode (codec total)", "in-process", "encode_us"),
    ("- of which field walk `_dump`", "in-process", "encode_walk_us"),
    ("- of which `orjson.dumps` of the head", "in-process", "encode_json_us"),
    ("- of which `b''.join` (copies the blobs)", "in-process", "encode_join_us"),
    ("`ZBytes(payload)`: Zenoh's copy of the put payload", "in-process", "zbytes_in_us"),
    ("sender: build, in the bus run (callback)", "bus run", "sender_build_us"),
    ("sender: `pub.put` = encode + Zenoh put, in the bus run", "bus run", "sender_put_us"),
    ("raw Zenoh one way, at callback entry (bytes only)", "2 processes", "raw_entry_us"),
    ("raw Zenoh one way, after `to_bytes()`", "2 processes", "raw_copied_us"),
    ("bus one way, at `_on_sample` entry (callback run)", "2 processes", "bus_entry_us"),
    ("`ZBytes.to_bytes()`: receiver's copy", "in-process", "zbytes_out_us"),
    ("decode (codec total, incl. validation)", "in-process", "decode_us"),
    ("- of which `orjson.loads` of the head", "in-process", "decode_json_us"),
    ("- of which walk `_load` (array views)", "in-process", "decode_walk_us"),
    ("- of which `model_validate` (pydantic + validators)", "in-process", "decode_validate_us"),
    ("`to_bytes()` + decode together (the bus's receive work)", "in-process", "receive_us"),
    ("**bus one way, publish-to-callback**", "2 processes", "bus_callback_us"),
    ("bridge hop, thread -> asyncio task", "in-process", "bridge_hop_us"),
    ("bus one way, at `_on_sample` entry (asyncio run)", "2 processes", "bus_asyncio_entry_us"),
    ("bus one way, asyncio consumer task", "2 processes", "bus_asyncio_us"),
    ("derived: sender side of the typed path (bus entry - raw entry)", "derived", "derived_sender_us"),
    ("derived: receiver side, callback (callback - entry)", "derived", "derived_receiver_us"),
    ("derived: receiver side, asyncio (consumer - entry)", "derived", "derived_hop_us"),
    ("sum of parts: build + encode + raw entry + to_bytes + decode", "derived", "sum_of_parts_us"),
)


def _render(report: dict[str, Any]) -> str:
    lines: list[str] = []
    machine = report["machine"]
    settings = report["settings"]
    payloads = report["payloads"]
    lines += [
        "# vlacell bus benchmark",
        "",
        f"- command: `{report['command']}` ({report['date_utc']} UTC)",
        f"- machine: {machine['platform']}, {machine['cpu']}, os.cpu_count()={machine['cpu_count']}, "
        f"load average at start {' / '.join(f'{x:.2f}' for x in machine['loadavg_at_start'])}",
        f"- python {machine['python']}; " + ", ".join(f"{k} {v}" for k, v in machine["versions"].items()),
        f"- Zenoh `transport/shared_memory` (this run): `{json.dumps(machine['zenoh_shared_memory'])}`",
        f"- settings: rounds={settings['rounds']}, count={settings['count']} (+{settings['warmup']} warm-up) "
        "per series (transport x payload x regime), streaming "
        f"{settings['throughput_s']:.1f} s per payload, receiver mode and round",
        "- latency: one way between two processes on loopback TCP, `time.monotonic_ns()` stamped before the "
        "message is built; callback = typed bus to the first line of a `callback=` subscription "
        "(publish-to-callback); asyncio = typed bus to `await sub.get()` in the consumer task; gRPC = "
        "LeRobot pickle + chunked `SendObservations` to the server handler after unpickling; raw = raw "
        "Zenoh bytes of the same size to callback entry",
        "- figures: median over rounds of each round's p50 / p99 (us); gRPC / callback = median of the "
        "per-round ratios [range]; memcpy = `np.copyto` of the payload bytes, hot (back to back) / paced "
        "(one copy per send period)",
        "",
        "| payload | wire bytes Zenoh / gRPC | memcpy hot / paced (us) |",
        "|---|---:|---:|",
    ]
    for label, p in payloads.items():
        m = p["memcpy_us"]
        lines.append(
            f"| {label} | {_fmt(p['zenoh_wire_bytes'])} / {_fmt(p['grpc_wire_bytes'])} "
            f"| {m['hot']:.2f} / {m['paced']:.1f} |"
        )
    for regime in REGIMES:
        one = regime == ONE
        lines += [
            "",
            f"## {REGIME_TITLES[regime]}",
            "",
            "| payload | Zenoh callback p50 / p99 | Zenoh asyncio p50 / p99 | gRPC p50 / p99 "
            "| raw Zenoh p50 / p99 | gRPC / callback p50 [range] | gRPC / asyncio p50 "
            "| callback / memcpy hot"
            + ("" if one else " (paced)")
            + " | "
            + (
                "msgs/s one in flight: callback / asyncio / gRPC"
                if one
                else "delivered / sent: cb, asyncio, gRPC"
            )
            + " |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for label, p in payloads.items():
            s = p["summary"][regime]
            if one:
                tput = " / ".join(_fmt(s[t]["rate_per_s"]) for t in (CALLBACK, ASYNCIO, GRPC))
                memcpy = f"{s['callback_over_memcpy_hot']:.0f}x"
            else:
                tput = ", ".join(f"{s[t]['received']}/{s[t]['sent']}" for t in (CALLBACK, ASYNCIO, GRPC))
                memcpy = f"{s['callback_over_memcpy_hot']:.0f}x ({s['callback_over_memcpy_paced']:.1f}x)"
            lines.append(
                f"| {label} | {_pp(s[CALLBACK])} | {_pp(s[ASYNCIO])} | {_pp(s[GRPC])} | {_pp(s[RAW])} "
                f"| {s['grpc_over_callback']:.2f}x [{_spread(s['grpc_over_callback_rounds'])}] "
                f"| {s['grpc_over_asyncio']:.2f}x | {memcpy} | {tput} |"
            )
    if all("stream" in p for p in payloads.values()):
        lines += [
            "",
            "## Streaming throughput (publisher back to back, not waiting; median over rounds)",
            "",
            "gRPC: LeRobot's client has one blocking `SendObservations` in flight, so its throughput is its "
            "one-in-flight rate (above).",
            "",
            "| payload | Zenoh to callback msgs/s (MB/s) | delivered / sent | Zenoh to asyncio msgs/s (MB/s) "
            "| delivered / sent | gRPC msgs/s (MB/s) |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for label, p in payloads.items():
            st = p["stream"]
            zb, gb = p["zenoh_wire_bytes"], p["grpc_wire_bytes"]

            def cell(rate: float, nbytes: int) -> str:
                return f"{_fmt(rate)} ({rate * nbytes / 1e6:.0f})"

            lines.append(
                f"| {label} | {cell(st[CALLBACK]['delivered_per_s'], zb)} "
                f"| {st[CALLBACK]['delivered']}/{st[CALLBACK]['sent']} "
                f"| {cell(st[ASYNCIO]['delivered_per_s'], zb)} | {st[ASYNCIO]['delivered']}/{st[ASYNCIO]['sent']} "
                f"| {cell(st[GRPC]['delivered_per_s'], gb)} |"
            )
    lines += ["", "## Targets (observation)", ""]
    for target in report["targets"]:
        verdict = "MET" if target["met"] else "MISSED"
        extra = f" [rounds {_spread(target['range'])}]" if "range" in target else ""
        lines.append(
            f"- {REGIME_TITLES[target['regime']].split(' (')[0]}: {target['name']}: "
            f"{target['value']:.2f}x{extra} (target {target['want']}) -> **{verdict}**"
        )
    lines += [
        "",
        "## Per round (p50 / p99, us)",
        "",
        "| payload | regime | round | transport order | callback | asyncio | gRPC | raw | gRPC / callback "
        "| intact (checked) |",
        "|---|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for case in CASES:
        for regime in REGIMES:
            for r in report["rounds"]:
                res = r["results"]
                cb, asy = res[CALLBACK][case.label][regime], res[ASYNCIO][case.label][regime]
                g, raw = res[GRPC][case.label][regime], res[RAW][case.label][regime]
                lines.append(
                    f"| {case.label} | {regime} | {r['round']} | {', '.join(r['order'])} | {_pp(cb)} "
                    f"| {_pp(asy)} | {_pp(g)} | {_pp(raw)} | {_ratio(g['p50_us'], cb['p50_us']):.2f}x "
                    f"| {cb['intact'] + asy['intact']}/{cb['checked'] + asy['checked']} |"
                )
    breakdown = report.get("breakdown")
    if breakdown:
        labels = [c.label for c in CASES]
        lines += [
            "",
            "## Breakdown (medians, us)",
            "",
            "hot = in-process back to back, two-process figures from the one-in-flight regime; paced = "
            "in-process one call per send period, two-process figures from the paced regime. Paced in-process "
            "steps are each timed cold, on their own; in the bus they follow one another (later steps find "
            "warmer caches), so the sum of parts over-counts somewhat.",
            "",
            "| stage | measured | " + " | ".join(f"{label} hot | {label} paced" for label in labels) + " |",
            "|---|---|" + "---:|---:|" * len(labels),
        ]
        for name, where, key in BREAKDOWN_ROWS:
            cells = []
            for label in labels:
                for temp in ("hot", "paced"):
                    value = breakdown[label][temp].get(key)
                    cells.append("-" if value is None else f"{value:.1f}")
            if all(c == "-" for c in cells):
                continue
            lines.append(f"| {name} | {where} | " + " | ".join(cells) + " |")
    round_s = "; ".join(
        f"{r['wall_s']:.0f} s"
        + (f", CPU busy {r['cpu']['busy_pct']:.0f}% / steal {r['cpu']['steal_pct']:.1f}%" if r["cpu"] else "")
        + f", load after {r['loadavg_after'][0]:.2f}"
        for r in report["rounds"]
    )
    lines += ["", f"Run time: {report['wall_s']:.0f} s. Rounds: {round_s}. Raw figures: `{report['json']}`."]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
