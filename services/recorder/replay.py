"""``vlacell replay FILE.mcap``: republish a recording onto the bus with its original timing.

Every typed and raw message of the file (images re-attached, exactly the payload that crossed the bus) is put
on its original key, moved to the target cell (``--cell``), in log-time order:

- timing: message ``i`` goes out at ``t0 + (log_time_i - log_time_first) / rate``, from a timing thread that
  sleeps to just before the instant and spins the last 0.3 ms; a prefetch thread reads, re-attaches images and
  encodes ahead of it; ``--max`` publishes as fast as the subscribers keep up (lossless publishers block on congestion);
- ``--topics`` / ``--exclude``: topic names of the table or key expressions below the cell;
- ``--start-offset-s``: skip the first seconds of the recording; ``--loop``: start over at the end (Ctrl-C ends);
- ``--evaluate``: policy evaluation mode (:mod:`services.recorder.evaluate`).

Threading: the asyncio loop opens and closes the bus; the timing and prefetch threads do the replay. The GIL
switch interval is lowered to 0.5 ms and the heap frozen for the collector while it runs.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pydantic_settings import SettingsConfigDict

from services.recorder.reader import EpisodeFile, RecordingError, open_episode
from services.recorder.recording import KeyFilter
from shared.bus import Bus, RawPublisher
from shared.cli import say
from shared.logs import configure_logging
from shared.settings import ServiceSettings, load_settings
from shared.topics import TOPICS, cell_key, cell_pattern

log = logging.getLogger(__name__)
_SPIN_S = 0.0003
_PREFETCH = 512  # messages read ahead of the clock


class ReplaySettings(ServiceSettings):
    """Where to replay: the cell and bus settings (``--cell``, ``--bus.*``; environment ``VLACELL_*``)."""

    model_config = SettingsConfigDict(env_prefix="VLACELL_REPLAY_")


def retarget(key: str, cell: str) -> str:
    """``vlacell/<any cell>/rest`` -> the same key in ``cell``. Raises ``ValueError`` for a foreign key."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != "vlacell":
        raise ValueError(f"{key!r} is not a vlacell key")
    return cell_key(cell, parts[2])


def filter_patterns(cell: str, names: Sequence[str]) -> list[str]:
    """Topic names or relative key expressions -> key expressions of ``cell``."""
    return [TOPICS[n].pattern(cell) if n in TOPICS else cell_key(cell, n) for n in names]


def declare_publishers(
    episode: EpisodeFile, bus: Bus, keep: Callable[[str], bool]
) -> dict[str, RawPublisher]:
    """A raw publisher for every key of ``episode``, moved to ``bus``'s cell, that ``keep`` accepts."""
    keys = (retarget(recorded, bus.cell) for recorded in episode.topics())
    return {key: bus.raw_publisher(key) for key in keys if keep(key)}


@dataclass
class ReplayStats:
    """What a replay did: messages per key, the lateness of each send (s, actual - scheduled), loops."""

    sent: dict[str, int] = field(default_factory=dict)
    lateness_s: list[float] = field(default_factory=list)
    send_times_s: list[float] = field(default_factory=list)
    loops: int = 0
    elapsed_s: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.sent.values())


async def replay(
    episode: EpisodeFile,
    bus: Bus,
    *,
    rate: float | None = 1.0,
    keep: Callable[[str], bool] = lambda _key: True,
    start_offset_s: float = 0.0,
    loop: bool = False,
    max_loops: int | None = None,
) -> ReplayStats:
    """Republish ``episode`` on ``bus`` (see the module docstring). ``rate`` None = as fast as possible.

    ``keep`` is applied to the retargeted key. Raises ``ValueError`` for a non-positive rate,
    :class:`~services.recorder.reader.RecordingError` for an unreadable file."""
    if rate is not None and rate <= 0:
        raise ValueError(f"rate must be positive, got {rate}")
    publishers = declare_publishers(episode, bus, keep)  # before the clock starts: none on the hot path
    stats = ReplayStats()
    # The prefetch thread decodes while the loop waits to send: hand the GIL over in 0.5 ms, not Python's 5 ms.
    # Everything alive now is moved out of the collector's view: a full collection over a big heap (torch in the
    # same process) would otherwise stall the clock by 5-10 ms.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, 0.0005))
    gc.collect()
    gc.freeze()
    try:
        start_ns = episode.start_ns + int(start_offset_s * 1e9)
        await asyncio.to_thread(_replay_loops, episode, bus.cell, publishers, stats, rate, keep,
                                start_ns=start_ns, loop=loop, max_loops=max_loops)  # fmt: skip
    finally:
        gc.unfreeze()
        sys.setswitchinterval(switch)
    return stats


def _replay_loops(
    episode: EpisodeFile,
    cell: str,
    publishers: dict[str, RawPublisher],
    stats: ReplayStats,
    rate: float | None,
    keep: Callable[[str], bool],
    *,
    start_ns: int,
    loop: bool,
    max_loops: int | None,
) -> None:
    """The timing loop, on its own thread: ``time.sleep`` (clock_nanosleep, no GIL held) to just before each
    instant, then a spin of at most ``_SPIN_S``."""
    began = time.perf_counter()
    while True:
        items: queue.Queue[tuple[str, bytes, str, int] | None] = queue.Queue(maxsize=_PREFETCH)
        reader = threading.Thread(target=_prefetch, args=(episode, cell, keep, start_ns, items),
                                  name="replay-prefetch", daemon=True)  # fmt: skip
        reader.start()
        while reader.is_alive() and not items.full():  # read ahead before the clock starts
            time.sleep(0.005)
        first: int | None = None
        t0 = 0.0
        while (item := items.get()) is not None:
            key, payload, encoding, log_time_ns = item
            if first is None:
                first, t0 = log_time_ns, time.perf_counter()
            if rate is not None:
                target = t0 + (log_time_ns - first) / 1e9 / rate
                delay = target - time.perf_counter()
                if delay > _SPIN_S:
                    time.sleep(delay - _SPIN_S)
                while time.perf_counter() < target:
                    pass
                stats.lateness_s.append(time.perf_counter() - target)
            publishers[key].put(payload, encoding)
            stats.send_times_s.append(time.perf_counter() - t0)
            stats.sent[key] = stats.sent.get(key, 0) + 1
        reader.join()
        stats.loops += 1
        if not loop or (max_loops is not None and stats.loops >= max_loops) or first is None:
            break
    stats.elapsed_s = time.perf_counter() - began


def _prefetch(
    episode: EpisodeFile,
    cell: str,
    keep: Callable[[str], bool],
    start_ns: int,
    out: queue.Queue[tuple[str, bytes, str, int] | None],
) -> None:
    """Prefetch thread: read, re-attach images and encode ahead of the timing loop; ``None`` marks the end."""
    try:
        for record in episode.iter_messages(start_ns=start_ns):
            key = retarget(record.key, cell)
            if keep(key):
                out.put((key, record.wire_payload(), record.encoding, record.log_time_ns))
    except (RecordingError, ValueError) as exc:
        log.error("replay stopped: the recording is unreadable here", extra={"error": str(exc)[:300]})
    finally:
        out.put(None)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vlacell replay",
        description="Republish an MCAP recording onto the bus (original timing, a rate factor, or as fast as "
        "possible), or evaluate the running policy service on it (--evaluate).",
        epilog="Cell and bus: --cell NAME, --bus.mode, --bus.connect, ... (as every vlacell command; "
        "environment VLACELL_CELL, VLACELL_BUS__*).",
    )
    parser.add_argument("file", type=Path)
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    timing.add_argument("--max", action="store_true", help="as fast as the subscribers keep up")
    parser.add_argument("--topics", nargs="+", default=[], help="only these topic names / key expressions")
    parser.add_argument("--exclude", nargs="+", default=[], help="not these")
    parser.add_argument("--start-offset-s", type=float, default=0.0)
    parser.add_argument("--loop", action="store_true", help="start over at the end until Ctrl-C")
    parser.add_argument("--evaluate", action="store_true", help="policy evaluation mode (see vlacell docs)")
    parser.add_argument("--report", type=Path, help="evaluation report (JSON); default FILE.eval.json")
    parser.add_argument("--query-every-s", type=float, default=0.5, help="evaluation: one chunk per this")
    parser.add_argument("--timeout-s", type=float, default=30.0,
                        help="evaluation: wait this long per chunk, then go on (counted as unanswered)")  # fmt: skip
    parser.add_argument("--linear-scale-mps", type=float, default=None,
                        help="evaluation: the robot's linear scale when recorded (default 0.05)")  # fmt: skip
    parser.add_argument("--angular-scale-radps", type=float, default=0.25)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 done, 1 unreadable file or evaluation failure, 2 bad arguments."""
    args, rest = _parser().parse_known_args(list(sys.argv[1:] if argv is None else argv))
    settings = load_settings(ReplaySettings, rest, "vlacell replay")
    configure_logging(settings.log_level, settings.log_format)
    try:
        episode = open_episode(args.file)
    except RecordingError as exc:
        say(f"error: {exc}", err=True)
        return 1
    if args.evaluate:
        from services.recorder.evaluate import run_evaluation

        return asyncio.run(run_evaluation(episode, settings, args))
    keep = KeyFilter(filter_patterns(settings.cell, args.topics) or [cell_pattern(settings.cell)],
                     filter_patterns(settings.cell, args.exclude))  # fmt: skip
    return asyncio.run(_run(episode, settings, args, keep))


async def _run(
    episode: EpisodeFile, settings: ReplaySettings, args: argparse.Namespace, keep: KeyFilter
) -> int:
    bus = Bus(settings.bus, cell=settings.cell, service="replay")
    await bus.open()
    try:
        await asyncio.sleep(0.5)  # let subscribers' declarations reach this session
        duration = episode.duration_ns / 1e9
        say(f"replaying {args.file} ({duration:.1f} s, {sum(episode.topics().values())} messages) into cell "
              f"{settings.cell!r} at {'max speed' if args.max else f'{args.rate:g}x'}", err=True)  # fmt: skip
        stats = await replay(episode, bus, rate=None if args.max else args.rate, keep=keep,
                             start_offset_s=args.start_offset_s, loop=args.loop)  # fmt: skip
    except KeyboardInterrupt:
        return 0
    finally:
        await bus.close()
    late = sorted(stats.lateness_s)
    p99 = f", lateness p99 {late[int(0.99 * (len(late) - 1))] * 1e3:.2f} ms" if late else ""
    say(f"sent {stats.total} messages on {len(stats.sent)} keys in {stats.elapsed_s:.2f} s "
          f"({stats.total / max(stats.elapsed_s, 1e-9):.0f} msg/s){p99}")  # fmt: skip
    return 0
