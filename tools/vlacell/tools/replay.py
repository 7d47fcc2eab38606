"""``vlacell replay FILE.mcap``: republish a recording onto the bus with its original timing.

Every typed and raw message of the file (images re-attached, exactly the payload that crossed the bus) is put
on its original key, moved to the target cell (``--cell``), in log-time order:

- timing: message ``i`` goes out at ``t0 + (log_time_i - log_time_first) / rate``, from a timing thread that
  sleeps to just before the instant and spins the last 0.3 ms; a prefetch thread reads, re-attaches images and
  encodes ahead of it; ``--max`` publishes as fast as the subscribers keep up (lossless publishers block on congestion);
- ``--topics`` / ``--exclude``: topic names of the table or key expressions below the cell;
- ``--start-offset-s``: skip the first seconds of the recording; ``--loop``: start over at the end (Ctrl-C ends);
- ``--evaluate``: policy evaluation mode (:mod:`vlacell.tools.evaluate`).

Threading: the asyncio loop opens and closes the bus; the timing and prefetch threads do the replay. The GIL
switch interval is lowered to 0.5 ms and the heap frozen for the collector while it runs.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pydantic_settings import SettingsConfigDict

from vlacell.contracts.topics import TOPICS, cell_key
from vlacell.core.bus import Bus, RawPublisher
from vlacell.core.settings import ServiceSettings
from vlacell.mcap.reader import EpisodeFile, RecordingError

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


async def wait_for_subscribers(
    publishers: dict[str, RawPublisher], timeout_s: float = 2.0, settle_s: float = 0.05
) -> int:
    """Wait until the subscribers of the cell are known here: at least one publisher matches and the set of
    matching ones has not changed for ``settle_s``, or ``timeout_s`` passed. Returns how many match.

    A recording's keys include some nobody listens to (that is normal), so "every key matched" cannot be the
    rule; Zenoh delivers one session's declarations together, so a stable, non-empty set means the listening
    services are all known."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    matched: frozenset[str] = frozenset()
    stable_since = loop.time()
    while loop.time() < deadline:
        now_matched = frozenset(key for key, pub in publishers.items() if pub.matching)
        if now_matched != matched:
            matched, stable_since = now_matched, loop.time()
        elif matched and loop.time() - stable_since >= settle_s:
            break
        await asyncio.sleep(0.002)
    return len(matched)


def declare_publishers(
    episode: EpisodeFile, bus: Bus, keep: Callable[[str], bool]
) -> dict[str, RawPublisher]:
    """A raw publisher for every key of ``episode``, moved to ``bus``'s cell, that ``keep`` accepts."""
    keys = (retarget(recorded, bus.cell) for recorded in episode.topics())
    return {key: bus.raw_publisher(key) for key in keys if keep(key)}


@dataclass
class ReplayStats:
    """What a replay did: messages per key, the lateness of each send (s, actual - scheduled), loops, and how
    many of its keys had a subscriber when it began."""

    sent: dict[str, int] = field(default_factory=dict)
    subscribed_keys: int = 0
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
    wait_subscribers_s: float = 2.0,
) -> ReplayStats:
    """Republish ``episode`` on ``bus`` (see the module docstring). ``rate`` None = as fast as possible.

    ``keep`` is applied to the retargeted key. Before the first message, waits up to ``wait_subscribers_s``
    for the cell's subscribers to be known (:func:`wait_for_subscribers`). Raises ``ValueError`` for a
    non-positive rate, :class:`~vlacell.mcap.reader.RecordingError` for an unreadable file."""
    if rate is not None and rate <= 0:
        raise ValueError(f"rate must be positive, got {rate}")
    publishers = declare_publishers(episode, bus, keep)  # before the clock starts: none on the hot path
    stats = ReplayStats()
    stats.subscribed_keys = await wait_for_subscribers(publishers, wait_subscribers_s)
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
