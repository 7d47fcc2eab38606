"""Baseline transport benchmark: LeRobot's own async-inference gRPC transport.

This reproduces, on the wire, what ``lerobot.async_inference.robot_client.RobotClient.send_observation``
and ``lerobot.async_inference.policy_server.PolicyServer.SendObservations`` do for every observation:

client (this process)
    ``pickle.dumps(observation)`` -> ``send_bytes_in_chunks(..., services_pb2.Observation)`` as the
    request iterator of ONE client-streaming ``SendObservations`` call, blocking until it returns.
server (a separate, ``spawn``-ed process)
    ``receive_bytes_in_chunks(request_iterator, None, shutdown_event)`` -> ``pickle.loads`` -> return
    ``services_pb2.Empty()``. The gRPC server uses ``ThreadPoolExecutor(max_workers=4)`` as LeRobot does.

The observation is a plain dict mirroring the fields of LeRobot's ``TimedObservation`` dataclass
(``timestamp``, ``timestep``, ``observation``, ``must_go``) plus ``send_ns``. ``TimedObservation`` itself
is not used because importing ``lerobot.async_inference.helpers`` pulls in ``lerobot.policies`` (and
with it ``transformers``), taking several seconds and thousands of modules; the pickled size differs only
by the class reference (a few tens of bytes).

Latency is one way, publish-to-handler: the client writes ``time.monotonic_ns()`` into ``send_ns`` just
before pickling; the server computes ``time.monotonic_ns() - send_ns`` right after unpickling.
``CLOCK_MONOTONIC`` is system-wide on Linux, so both processes share the same clock.

:class:`GrpcBaseline` keeps one server process and one channel for several series in a row (paced or back to
back, any payload), as ``benchmarks/bus.py`` uses it; ``run_grpc_baseline`` and ``run_grpc_throughput`` start
their own. Back to back, each blocking ``SendObservations`` call is issued as soon as the previous returned:
one observation in flight, which is how ``RobotClient`` sends.
"""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import multiprocessing as mp
import queue
import threading
import time
import traceback
from concurrent import futures
from dataclasses import dataclass, field
from multiprocessing.queues import Queue as MpQueue
from multiprocessing.synchronize import Event as MpEvent
from typing import Any

import grpc  # type: ignore[import-untyped]
import numpy as np
import numpy.typing as npt
from lerobot.transport import services_pb2, services_pb2_grpc  # type: ignore[import-untyped]
from lerobot.transport.utils import (  # type: ignore[import-untyped]
    MAX_MESSAGE_SIZE,
    bytes_to_python_object,
    grpc_channel_options,
    python_object_to_bytes,
    receive_bytes_in_chunks,
    send_bytes_in_chunks,
)

HOST = "127.0.0.1"
QUEUE_TIMEOUT_S = 60.0
"""Upper bound (seconds) on every wait for the server process (port, results)."""
SERVER_MAX_LIFETIME_S = 900.0
"""Upper bound (seconds) on how long a server process waits for the stop signal."""
RPC_TIMEOUT_S = 30.0
"""Deadline (seconds) for one ``SendObservations`` call."""
SERVER_MAX_WORKERS = 4
"""Same thread-pool size as ``lerobot.async_inference.policy_server.serve``."""
SERVER_OPTIONS: list[tuple[str, int]] = [
    # LeRobot's PolicyServer passes no options (gRPC's default receive limit is 4 MiB, the same value);
    # LeRobot's learner server sets exactly these two. Stated explicitly so the limits are visible.
    ("grpc.max_receive_message_length", MAX_MESSAGE_SIZE),
    ("grpc.max_send_message_length", MAX_MESSAGE_SIZE),
]


@dataclass
class GrpcResult:
    """Latencies of one latency run.

    Attributes:
        latencies_ns: One-way publish-to-handler latency per measured message, in nanoseconds,
            in send order (warm-up messages excluded).
        payload_bytes: Size of the pickled observation of the first measured message, in bytes.
        elapsed_ns: Client time from the start of the first measured send to the return of the last call.
    """

    latencies_ns: list[int] = field(default_factory=list)
    payload_bytes: int = 0
    elapsed_ns: int = 0

    @property
    def rate_per_s(self) -> float:
        """Measured messages per second of client time (the pace when paced; the call rate back to back)."""
        return len(self.latencies_ns) / (self.elapsed_ns / 1e9) if self.elapsed_ns > 0 else 0.0

    @property
    def p50_us(self) -> float:
        """Median latency in microseconds."""
        return float(np.percentile(np.asarray(self.latencies_ns, dtype=np.float64), 50)) / 1e3

    @property
    def p99_us(self) -> float:
        """99th-percentile latency in microseconds."""
        return float(np.percentile(np.asarray(self.latencies_ns, dtype=np.float64), 99)) / 1e3


class _BenchServicer(services_pb2_grpc.AsyncInferenceServicer):  # type: ignore[misc]
    """``SendObservations`` handler doing what ``PolicyServer.SendObservations`` does on the wire."""

    def __init__(self, shutdown_event: threading.Event) -> None:
        self._shutdown_event = shutdown_event
        self._lock = threading.Lock()
        self.latencies_ns: list[int] = []

    def SendObservations(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        received = receive_bytes_in_chunks(request_iterator, None, self._shutdown_event, "[BENCH SERVER]")
        if received is None:
            context.abort(grpc.StatusCode.CANCELLED, "stream ended without TRANSFER_END")
        timed_observation = bytes_to_python_object(received)
        # The "callback": the object is available to user code from here on.
        latency_ns = time.monotonic_ns() - timed_observation["send_ns"]
        with self._lock:
            self.latencies_ns.append(latency_ns)
        return services_pb2.Empty()

    def snapshot(self) -> list[int]:
        """Copy of the latencies recorded so far, in nanoseconds."""
        with self._lock:
            return list(self.latencies_ns)

    def take(self) -> list[int]:
        """The latencies recorded since the last ``take`` (in handling order), in nanoseconds; clears them."""
        with self._lock:
            taken, self.latencies_ns = self.latencies_ns, []
        return taken


def _server_main(result_queue: MpQueue[Any], command_queue: MpQueue[Any], stop_event: MpEvent) -> None:
    """Entry point of the server process: serve until ``stop_event``, then report the remaining latencies (ns).

    ``"take"`` on ``command_queue`` answers ``("latencies", [...])`` with the latencies recorded since the
    previous take (so one server can serve several measurement series); ``"stop"`` stops it.
    """
    server: grpc.Server | None = None
    try:
        servicer = _BenchServicer(threading.Event())
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=SERVER_MAX_WORKERS), options=SERVER_OPTIONS
        )
        services_pb2_grpc.add_AsyncInferenceServicer_to_server(servicer, server)
        port = server.add_insecure_port(f"{HOST}:0")
        if port == 0:
            raise RuntimeError(f"could not bind {HOST}:0")
        server.start()
        result_queue.put(("port", port))
        deadline = time.monotonic() + SERVER_MAX_LIFETIME_S
        parent = mp.parent_process()
        # Poll, so the server also stops within a second if the parent process dies without telling it.
        while not stop_event.is_set() and time.monotonic() < deadline:
            if parent is not None and not parent.is_alive():
                break
            try:
                command = command_queue.get(timeout=1.0)
            except queue.Empty:
                continue
            if command == "take":
                result_queue.put(("latencies", servicer.take()))
            elif command == "stop":
                break
        server.stop(grace=1.0).wait(5.0)
        server = None
        result_queue.put(("result", servicer.take()))
    except Exception:
        result_queue.put(("error", traceback.format_exc()))
        raise
    finally:
        if server is not None:
            server.stop(grace=None)


def _get_message(result_queue: MpQueue[Any], expected: str, proc: mp.process.BaseProcess) -> Any:
    """Wait (bounded by ``QUEUE_TIMEOUT_S`` seconds) for a ``(expected, value)`` message from the server."""
    deadline = time.monotonic() + QUEUE_TIMEOUT_S
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"no {expected!r} from the gRPC server process within {QUEUE_TIMEOUT_S} s")
        try:
            kind, value = result_queue.get(timeout=min(remaining, 1.0))
        except queue.Empty:
            if not proc.is_alive():
                raise RuntimeError(f"gRPC server process exited with code {proc.exitcode}") from None
            continue
        if kind == "error":
            raise RuntimeError(f"gRPC server process failed:\n{value}")
        if kind != expected:
            raise RuntimeError(f"expected {expected!r} from the gRPC server process, got {kind!r}")
        return value


class _ServerProcess:
    """Context manager: a spawned gRPC server process; yields its port, collects its latencies (ns)."""

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        self._queue: MpQueue[Any] = ctx.Queue()
        self._commands: MpQueue[Any] = ctx.Queue()
        self._stop = ctx.Event()
        self._proc = ctx.Process(
            target=_server_main, args=(self._queue, self._commands, self._stop), daemon=True
        )
        self.port = 0
        self.latencies_ns: list[int] = []
        """After exit: the latencies recorded since the last :meth:`take` (all of them if none was taken)."""

    def __enter__(self) -> _ServerProcess:
        self._proc.start()
        try:
            self.port = int(_get_message(self._queue, "port", self._proc))
        except BaseException:
            self._kill()
            raise
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self._stop.set()
        self._commands.put("stop")
        try:
            if exc_type is None:
                self.latencies_ns = list(_get_message(self._queue, "result", self._proc))
            self._proc.join(QUEUE_TIMEOUT_S)
        finally:
            self._kill()
            for q in (self._queue, self._commands):
                q.close()
                q.join_thread()

    def take(self) -> list[int]:
        """The latencies (ns) the server recorded since the previous take, in handling order."""
        self._commands.put("take")
        return list(_get_message(self._queue, "latencies", self._proc))

    def _kill(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)


def _make_observation(payload: dict[str, npt.NDArray[Any]], timestep: int) -> dict[str, Any]:
    """Same content as LeRobot's ``TimedObservation`` (plus ``send_ns``), as a plain dict."""
    return {
        "timestamp": time.time(),  # RobotClient fills this with time.time() (seconds)
        "timestep": timestep,
        "observation": payload,
        "must_go": False,
        "send_ns": 0,
    }


def _send(stub: services_pb2_grpc.AsyncInferenceStub, observation: dict[str, Any]) -> int:
    """Stamp, pickle and send one observation as one ``SendObservations`` call.

    Returns:
        Size of the pickled observation in bytes.
    """
    observation["send_ns"] = time.monotonic_ns()
    observation_bytes = python_object_to_bytes(observation)  # == pickle.dumps(obs), as RobotClient does
    iterator = send_bytes_in_chunks(
        observation_bytes, services_pb2.Observation, log_prefix="[CLIENT] Observation", silent=True
    )
    stub.SendObservations(iterator, timeout=RPC_TIMEOUT_S)
    return len(observation_bytes)


def _open_channel(port: int) -> grpc.Channel:
    """Client channel with LeRobot's ``grpc_channel_options()`` (4 MiB limits, retries on)."""
    channel = grpc.insecure_channel(f"{HOST}:{port}", grpc_channel_options())
    grpc.channel_ready_future(channel).result(timeout=QUEUE_TIMEOUT_S)
    return channel


class GrpcBaseline:
    """One server process and one client channel, reused for several measurement series in a row.

    Use as a context manager; :meth:`latency` and :meth:`throughput` may be called any number of times.
    """

    def __init__(self) -> None:
        self._server = _ServerProcess()
        self._channel: grpc.Channel | None = None
        self._stub: services_pb2_grpc.AsyncInferenceStub | None = None
        self._timestep = 0

    def __enter__(self) -> GrpcBaseline:
        self._server.__enter__()
        try:
            self._channel = _open_channel(self._server.port)
            self._stub = services_pb2_grpc.AsyncInferenceStub(self._channel)
        except BaseException as exc:
            self._server.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            if self._channel is not None:
                self._channel.close()
        finally:
            self._server.__exit__(exc_type, exc, tb)

    def _send(self, payload: dict[str, npt.NDArray[Any]]) -> int:
        assert self._stub is not None, "use GrpcBaseline as a context manager"
        size = _send(self._stub, _make_observation(payload, self._timestep))
        self._timestep += 1
        return size

    def latency(
        self,
        payload: dict[str, npt.NDArray[Any]],
        n_messages: int,
        warmup: int = 20,
        rate_hz: float | None = None,
    ) -> GrpcResult:
        """One series: ``warmup`` + ``n_messages`` observations, paced at ``rate_hz`` or back to back.

        Back to back (``rate_hz`` None), each call is issued as soon as the previous blocking
        ``SendObservations`` returned: one message in flight, as ``RobotClient`` sends them.
        """
        if n_messages <= 0 or warmup < 0:
            raise ValueError("n_messages must be > 0 and warmup >= 0")
        if rate_hz is not None and rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self._server.take()  # discard anything recorded before this series
        period_ns = None if rate_hz is None else int(1e9 / rate_hz)
        payload_bytes = 0
        first_ns = 0
        next_ns = time.monotonic_ns()
        for i in range(warmup + n_messages):
            if period_ns is not None:
                delay_ns = next_ns - time.monotonic_ns()
                if delay_ns > 0:
                    time.sleep(delay_ns / 1e9)
                next_ns += period_ns
            if i == warmup:
                first_ns = time.monotonic_ns()
            size = self._send(payload)
            if i == warmup:
                payload_bytes = size
        elapsed_ns = time.monotonic_ns() - first_ns
        latencies = self._server.take()
        if len(latencies) != warmup + n_messages:
            raise RuntimeError(f"server handled {len(latencies)} messages, expected {warmup + n_messages}")
        return GrpcResult(latencies_ns=latencies[warmup:], payload_bytes=payload_bytes, elapsed_ns=elapsed_ns)

    def throughput(self, payload: dict[str, npt.NDArray[Any]], duration_s: float = 3.0) -> float:
        """Messages per second handled by the server, blocking calls back to back for ``duration_s``."""
        if duration_s <= 0:
            raise ValueError("duration_s must be > 0")
        warmup = 20
        self._server.take()
        for _ in range(warmup):
            self._send(payload)
        sent = 0
        start_ns = time.monotonic_ns()
        end_ns = start_ns + int(duration_s * 1e9)
        now_ns = start_ns
        while now_ns < end_ns:
            self._send(payload)
            sent += 1
            now_ns = time.monotonic_ns()
        handled = len(self._server.take()) - warmup
        if handled != sent:
            raise RuntimeError(f"server handled {handled} messages, client sent {sent}")
        return sent / ((now_ns - start_ns) / 1e9)


def run_grpc_baseline(
    payload: dict[str, npt.NDArray[Any]], n_messages: int, warmup: int = 20, rate_hz: float | None = None
) -> GrpcResult:
    """Measure one-way publish-to-handler latency of LeRobot's gRPC observation transport (own server).

    Args:
        payload: Observation dict of numpy arrays (sent as ``TimedObservation.observation``).
        n_messages: Number of measured messages (after warm-up).
        warmup: Number of messages sent first and discarded.
        rate_hz: If given, messages are sent on a fixed schedule of ``rate_hz`` messages per second;
            otherwise each is sent as soon as the previous ``SendObservations`` call has returned.

    Returns:
        ``GrpcResult`` with ``n_messages`` latencies in nanoseconds.
    """
    with GrpcBaseline() as baseline:
        return baseline.latency(payload, n_messages, warmup=warmup, rate_hz=rate_hz)


def run_grpc_throughput(payload: dict[str, npt.NDArray[Any]], duration_s: float = 3.0) -> float:
    """Measure throughput of LeRobot's gRPC observation transport, sending back-to-back (own server).

    Each observation is one blocking ``SendObservations`` call (as ``RobotClient`` does), issued as soon
    as the previous one returned, for ``duration_s`` seconds (after a short warm-up).

    Returns:
        Messages per second handled (received and unpickled) by the server.
    """
    with GrpcBaseline() as baseline:
        return baseline.throughput(payload, duration_s=duration_s)


def tiny_payload() -> dict[str, npt.NDArray[Any]]:
    """64-byte payload: ``{"data": uint8 (64,)}``."""
    return {"data": np.arange(64, dtype=np.uint8)}


def camera_payload() -> dict[str, npt.NDArray[Any]]:
    """Three 256x256x3 uint8 images plus a 7-float32 state (~576 KiB of array data)."""
    rng = np.random.default_rng(0)
    obs: dict[str, npt.NDArray[Any]] = {
        f"observation.images.camera{i}": rng.integers(0, 256, size=(256, 256, 3), dtype=np.uint8)
        for i in range(1, 4)
    }
    obs["observation.state"] = rng.standard_normal(7).astype(np.float32)
    return obs


def main() -> None:
    """Run both payloads with 300 messages and print p50/p99 (us) and throughput (msg/s)."""
    for name, payload in (("64B", tiny_payload()), ("3x256x256x3+7f32", camera_payload())):
        result = run_grpc_baseline(payload, n_messages=300)
        throughput = run_grpc_throughput(payload)
        print(
            f"grpc {name:>18}: pickled={result.payload_bytes} B  "
            f"p50={result.p50_us:.1f} us  p99={result.p99_us:.1f} us  "
            f"throughput={throughput:.0f} msg/s",
            flush=True,
        )


if __name__ == "__main__":
    main()
