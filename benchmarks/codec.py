"""In-process benchmark of the wire codec: encode and decode of the bus benchmark's messages, against the
codec of another git revision, in the same process and interleaved.

Run from the repository root::

    .venv/bin/python benchmarks/codec.py                    # this tree's codec against HEAD's (~1 min)
    .venv/bin/python benchmarks/codec.py --against 2ff975b  # against any revision that has the codec module

The baseline is ``shared/vlacell/contracts/messages/codec.py`` as ``git show REV:...`` prints it, loaded as
its own module next to this tree's (both use this tree's message models, so only the codec differs). Each
round times ``--count`` calls of every (message, step, codec) in an order that alternates per round, so both
codecs see the same machine state; a call is timed alone with ``time.perf_counter_ns`` (hot: back to back).
The table shows, per message and step, the median over rounds of each round's median, in us, and the ratio
baseline / this tree. Both codecs' payloads are checked to decode to equal messages first.

Messages: the 64 B ``Ping`` and the 3 x 256x256x3 uint8 + 7 float32 ``Observation`` of ``benchmarks/bus.py``
(its ``grpc_baseline`` arrays), a 50 x 7 ``ActionChunk`` and the test harness's ``RobotState`` sample.
Single-threaded; prints Markdown to stdout and exits 0, or 1 if the baseline cannot be loaded.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]  # the bus benchmark's payloads; the test harness's samples

import bus  # noqa: E402  (the bus benchmark's messages, so the two benchmarks measure the same payloads)

from tests.harness.samples import robot_state  # noqa: E402
from vlacell.contracts.messages import (  # noqa: E402
    ActionChunk,
    Header,
    Message,
    Ping,
)
from vlacell.contracts.messages import codec as current  # noqa: E402

CODEC_PATH = "shared/vlacell/contracts/messages/codec.py"


def _baseline(rev: str) -> ModuleType:
    """The codec module of ``rev``, loaded under its own name. Raises ``RuntimeError`` if git cannot show it."""
    done = subprocess.run(["git", "show", f"{rev}:{CODEC_PATH}"], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"git show {rev}:{CODEC_PATH} failed: {done.stderr.strip()}")
    path = Path(tempfile.mkdtemp(prefix="vlacell-codec-")) / "baseline_codec.py"
    path.write_text(done.stdout)
    spec = importlib.util.spec_from_file_location("baseline_codec", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _messages() -> dict[str, Message]:
    grpc = bus._grpc()
    header = Header(stamp_ns=1_797_000_000_000_000_000, seq=42, source="bench", frame_id="base")
    ping_payload = bus._ping_payload(grpc.tiny_payload())
    horizon = 50
    chunk = ActionChunk(
        header=header,
        observation_stamp_ns=header.stamp_ns,
        action_names=("vx", "vy", "vz", "wx", "wy", "wz", "gripper"),
        target_stamps_ns=header.stamp_ns + np.arange(horizon, dtype=np.int64) * 33_333_333,
        actions=np.random.default_rng(0).uniform(-1, 1, (horizon, 7)).astype(np.float32),
    )
    return {
        "Ping 64 B": Ping(
            header=header, sent_monotonic_ns=1, payload=ping_payload, checksum=zlib.crc32(ping_payload)
        ),
        "RobotState": robot_state(),
        "ActionChunk 50x7": chunk,
        "Observation 590 KB": bus._build("observation", grpc.camera_payload(), header),
    }


def _median_us(call: Callable[[], Any], count: int) -> float:
    samples = []
    for _ in range(count):
        start = time.perf_counter_ns()
        call()
        samples.append(time.perf_counter_ns() - start)
    return statistics.median(samples) / 1000.0


def _time_codec(codec: Any, msg: Message, payload: bytes, count: int) -> tuple[float, float]:
    """(encode us, decode us) medians of ``count`` calls each, after a warm-up."""
    cls = type(msg)
    for _ in range(50):
        codec.decode_as(cls, codec.encode(msg))
    return _median_us(lambda: codec.encode(msg), count), _median_us(
        lambda: codec.decode_as(cls, payload), count
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--against", default="HEAD", help="git revision of the baseline codec (default HEAD)")
    parser.add_argument("--rounds", type=int, default=7, help="rounds (default 7)")
    parser.add_argument("--count", type=int, default=500, help="timed calls per step and round (default 500)")
    args = parser.parse_args(argv)
    try:
        old = _baseline(args.against)
    except RuntimeError as exc:
        sys.stderr.write(f"{exc}\n")
        return 1
    codecs: dict[str, Any] = {"baseline": old, "this tree": current}
    messages = _messages()
    payloads = {
        (name, label): codec.encode(msg) for name, msg in messages.items() for label, codec in codecs.items()
    }
    for (name, label), payload in payloads.items():  # both codecs read each other's payloads, equal messages
        for reader in codecs.values():
            back = reader.decode_as(type(messages[name]), payload)
            assert current.encode(back) == current.encode(messages[name]), (
                f"{name}: {label}'s payload differs"
            )
    results: dict[tuple[str, str, str], list[float]] = {}
    for round_index in range(args.rounds):
        order = list(codecs.items()) if round_index % 2 == 0 else list(reversed(codecs.items()))
        for name, msg in messages.items():
            for label, codec in order:
                payload = payloads[(name, label)]
                encode_us, decode_us = _time_codec(codec, msg, payload, args.count)
                results.setdefault((name, "encode", label), []).append(encode_us)
                results.setdefault((name, "decode", label), []).append(decode_us)
    rev = subprocess.run(["git", "rev-parse", "--short", args.against], capture_output=True, text=True).stdout
    lines = [
        "# vlacell codec benchmark",
        "",
        f"- command: `{' '.join(sys.orig_argv)}` ({time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC)",
        f"- machine: {platform.platform()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}",
        f"- baseline: the codec of `{args.against}` ({rev.strip()}); {args.rounds} rounds x {args.count} calls",
        "",
        "| message | step | baseline us | this tree us | baseline / this tree |",
        "|---|---|---:|---:|---:|",
    ]
    for name in messages:
        for step in ("encode", "decode"):
            before = statistics.median(results[(name, step, "baseline")])
            after = statistics.median(results[(name, step, "this tree")])
            lines.append(f"| {name} | {step} | {before:.1f} | {after:.1f} | {before / after:.2f}x |")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
