"""``vlacell replay FILE.mcap``: republish a recording onto the bus with its original timing.

Every typed and raw message of the file (images re-attached, exactly the payload that crossed the bus) is put
on its original key, moved to the target cell (``--cell``), in log-time order:

- timing: message ``i`` goes out at ``t0 + (log_time_i - log_time_first) / rate``, from a timing thread that
  sleeps to just before the instant and spins the last 0.3 ms; a prefetch thread reads, re-attaches images and
  encodes ahead of it; ``--max`` publishes as fast as the subscribers keep up (lossless publishers block on congestion);
- ``--topics`` / ``--exclude``: topic names of the table or key expressions below the cell;
- ``--start-offset-s``: skip the first seconds of the recording; ``--loop``: start over at the end (Ctrl-C ends);
- ``--evaluate``: policy evaluation mode (:mod:`vlacell.tools.evaluate`).
- foreign topics (not ``vlacell/<cell>/...``, e.g. a rosbag2's ``/tf``) are replayed only where ``--map SRC=KEY``
  routes them (:func:`plan_routes`); unmapped ones are an error, or left out with ``--skip-unmapped``;
- every payload is checked before it is published (:class:`PayloadCheck`): on a key of the topic table it must
  decode as that topic's message; elsewhere its encoding must fit Zenoh. A payload that fails is not sent but
  counted (:attr:`ReplayStats.invalid`), so a partial replay is visible in the exit status.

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
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pydantic_settings import SettingsConfigDict

from vlacell.contracts.limits import MAX_ENCODING_CHARS
from vlacell.contracts.messages.base import SchemaError
from vlacell.contracts.messages.codec import DecodeError, decode, decode_as, encoding_of
from vlacell.contracts.topics import ROOT, TOPICS, Topic, cell_key, key_matches
from vlacell.core.bus import Bus, RawPublisher
from vlacell.core.settings import ServiceSettings
from vlacell.mcap.reader import EpisodeFile, Recorded, RecordingError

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


class RouteError(ValueError):
    """Topics of a recording that have nowhere to go in the cell: ``unmapped`` lists them."""

    def __init__(self, unmapped: Sequence[str]) -> None:
        shown = ", ".join(repr(t) for t in unmapped[:5]) + (
            f" and {len(unmapped) - 5} more" if len(unmapped) > 5 else ""
        )
        super().__init__(f"{len(unmapped)} topic(s) are not vlacell keys: {shown}; route them with --map SRC=KEY "
                         "(KEY: a topic name such as robot.state, or a key below the cell) or leave them out "
                         "with --skip-unmapped")  # fmt: skip
        self.unmapped = list(unmapped)


_WILD = set("*$?#")


def map_target(cell: str, key: str) -> str:
    """Where ``--map SRC=KEY`` sends a topic in ``cell``: a topic name of the table (without placeholders), a
    vlacell key of any cell (moved to ``cell``) or a key below the cell. Raises ``ValueError`` for a wildcard, an
    empty chunk or a topic name that needs placeholders."""
    if key in TOPICS:
        row = TOPICS[key]
        if row.placeholders:
            raise ValueError(
                f"topic {key} needs {', '.join(row.placeholders)}: give its key, e.g. {row.path}"
            )
        return row.key(cell)
    target = retarget(key, cell) if key.startswith(f"{ROOT}/") else cell_key(cell, key.strip("/"))
    chunks = target.split("/")
    if any(not c or _WILD & set(c) for c in chunks):
        raise ValueError(f"--map target {key!r} must be a concrete key (no empty chunks or wildcards)")
    return target


def parse_maps(cell: str, items: Sequence[str]) -> dict[str, str]:
    """``["SRC=KEY", ...]`` -> {recorded topic: key in ``cell``} (:func:`map_target`). Raises ``ValueError`` for
    an item without ``=``, a bad target or a source given twice."""
    out: dict[str, str] = {}
    for item in items:
        src, sep, key = item.rpartition("=")
        if not sep or not src or not key:
            raise ValueError(f"--map {item!r}: expected SRC=KEY")
        if src in out:
            raise ValueError(f"--map: {src!r} is mapped twice")
        out[src] = map_target(cell, key)
    return out


def plan_routes(
    topics: Iterable[str], cell: str, maps: Mapping[str, str] | None = None, *, skip_unmapped: bool = False
) -> tuple[dict[str, str], list[str]]:
    """Where each recorded topic goes in ``cell``: (routes {topic: key}, topics left out).

    A mapped topic goes where ``maps`` says (even a vlacell key), another vlacell key moves to ``cell``
    (:func:`retarget`). Raises :class:`RouteError` for unmapped foreign topics unless ``skip_unmapped``, and
    ``ValueError`` for a map whose source is not in ``topics``."""
    maps = dict(maps or {})
    topics = list(topics)
    missing = sorted(set(maps) - set(topics))
    if missing:
        raise ValueError(f"--map: no topic {', '.join(repr(m) for m in missing)} in the recording")
    routes: dict[str, str] = {}
    unmapped: list[str] = []
    for t in topics:
        if t in maps:
            routes[t] = maps[t]
            continue
        try:
            routes[t] = retarget(t, cell)
        except ValueError:
            unmapped.append(t)
    if unmapped and not skip_unmapped:
        raise RouteError(unmapped)
    return routes, unmapped


def vlacell_routes(episode: EpisodeFile, cell: str) -> dict[str, str]:
    """Every topic of a vlacell recording moved to ``cell``. Raises :class:`RouteError` for foreign topics."""
    return plan_routes(episode.topics(), cell)[0]


class InvalidPayload(ValueError):
    """A recorded payload that must not go on the bus (the reason is the message)."""


class PayloadCheck:
    """Checks a recorded message before it is republished on ``key`` and returns (payload, encoding).

    On a key of the topic table the message must be (or decode as) that topic's message type: a typed message of
    another type, a payload that does not decode, or one under a foreign encoding that does not decode as the
    topic's type raises :class:`InvalidPayload`. A foreign-encoded payload that does decode goes out under the
    vlacell encoding. On any other key the payload goes as is if its encoding fits Zenoh. Not thread-safe (one
    per prefetch thread)."""

    def __init__(self, cell: str) -> None:
        self._cell = cell
        self._topics: dict[str, Topic[Any] | None] = {}

    def _topic(self, key: str) -> Topic[Any] | None:
        if key not in self._topics:
            rows = [t for t in TOPICS.values() if key_matches(t.pattern(self._cell), key)]
            self._topics[key] = rows[0] if rows else None
        return self._topics[key]

    def __call__(self, key: str, record: Recorded) -> tuple[bytes, str]:
        row = self._topic(key)
        if record.message is not None:
            if row is not None and not isinstance(record.message, row.message):
                raise InvalidPayload(f"a {type(record.message).__name__} cannot go on {row.name}")
            return record.wire_payload(), record.encoding
        assert record.payload is not None
        if row is None:
            if len(record.encoding) > MAX_ENCODING_CHARS:
                raise InvalidPayload(
                    f"its encoding is {len(record.encoding)} characters (at most {MAX_ENCODING_CHARS})"
                )
            return record.payload, record.encoding
        try:
            message = decode(record.payload, record.encoding)
        except SchemaError:  # a foreign encoding label: the payload itself may still be a vlacell message
            try:
                decode_as(row.message, record.payload)
            except DecodeError as exc:
                raise InvalidPayload(
                    f"not a {row.message.__name__} for {row.name}: {str(exc)[:160]}"
                ) from exc
            return record.payload, encoding_of(row.message)
        except DecodeError as exc:
            raise InvalidPayload(f"does not decode: {str(exc)[:160]}") from exc
        if not isinstance(message, row.message):
            raise InvalidPayload(f"a {type(message).__name__} cannot go on {row.name}")
        return record.payload, record.encoding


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
    routes: Mapping[str, str], bus: Bus, keep: Callable[[str], bool]
) -> dict[str, RawPublisher]:
    """A raw publisher for every routed key (:func:`plan_routes`) that ``keep`` accepts."""
    return {key: bus.raw_publisher(key) for key in set(routes.values()) if keep(key)}


@dataclass
class ReplayStats:
    """What a replay did: messages per key, the lateness of each send (s, actual - scheduled), loops, how many
    of its keys had a subscriber when it began, payloads refused per key (with the first reason) and why reading
    stopped early (``error``; None when it did not)."""

    sent: dict[str, int] = field(default_factory=dict)
    invalid: dict[str, int] = field(default_factory=dict)
    invalid_reason: dict[str, str] = field(default_factory=dict)
    error: str | None = None
    subscribed_keys: int = 0
    lateness_s: list[float] = field(default_factory=list)
    send_times_s: list[float] = field(default_factory=list)
    loops: int = 0
    elapsed_s: float = 0.0

    @property
    def total(self) -> int:
        """Messages published."""
        return sum(self.sent.values())

    @property
    def refused(self) -> int:
        """Payloads not published because they failed :class:`PayloadCheck`."""
        return sum(self.invalid.values())


async def replay(
    episode: EpisodeFile,
    bus: Bus,
    *,
    rate: float | None = 1.0,
    routes: Mapping[str, str] | None = None,
    keep: Callable[[str], bool] = lambda _key: True,
    start_offset_s: float = 0.0,
    loop: bool = False,
    max_loops: int | None = None,
    wait_subscribers_s: float = 2.0,
) -> ReplayStats:
    """Republish ``episode`` on ``bus`` (see the module docstring). ``rate`` None = as fast as possible.

    ``routes`` says where each recorded topic goes (default: :func:`vlacell_routes`); ``keep`` is applied to
    the routed key. Before the first message, waits up to ``wait_subscribers_s`` for the cell's subscribers to
    be known (:func:`wait_for_subscribers`). A file that turns out unreadable part-way ends the replay with
    ``stats.error`` set. Raises ``ValueError`` for a non-positive rate, :class:`RouteError` for foreign topics
    without ``routes``."""
    if rate is not None and rate <= 0:
        raise ValueError(f"rate must be positive, got {rate}")
    routes = dict(routes) if routes is not None else vlacell_routes(episode, bus.cell)
    publishers = declare_publishers(routes, bus, keep)  # before the clock starts: none on the hot path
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
        await asyncio.to_thread(_replay_loops, episode, bus.cell, routes, publishers, stats, rate,
                                start_ns=start_ns, loop=loop, max_loops=max_loops)  # fmt: skip
    finally:
        gc.unfreeze()
        sys.setswitchinterval(switch)
    return stats


def _replay_loops(
    episode: EpisodeFile,
    cell: str,
    routes: Mapping[str, str],
    publishers: dict[str, RawPublisher],
    stats: ReplayStats,
    rate: float | None,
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
        check = PayloadCheck(cell)
        reader = threading.Thread(target=_prefetch, args=(episode, routes, publishers, check, start_ns, items, stats),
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
        if not loop or (max_loops is not None and stats.loops >= max_loops) or first is None or stats.error:
            break
    stats.elapsed_s = time.perf_counter() - began


def _prefetch(
    episode: EpisodeFile,
    routes: Mapping[str, str],
    publishers: Mapping[str, RawPublisher],
    check: PayloadCheck,
    start_ns: int,
    out: queue.Queue[tuple[str, bytes, str, int] | None],
    stats: ReplayStats,
) -> None:
    """Prefetch thread: read, re-attach images, check and encode ahead of the timing loop; ``None`` marks the
    end. Refused payloads are counted in ``stats`` (this thread is the only writer of ``invalid``)."""
    try:
        for record in episode.iter_messages(
            keys=[t for t, k in routes.items() if k in publishers], start_ns=start_ns
        ):
            key = routes[record.key]
            try:
                payload, encoding = check(key, record)
            except InvalidPayload as exc:
                stats.invalid[key] = stats.invalid.get(key, 0) + 1
                stats.invalid_reason.setdefault(key, f"{record.key} at {record.log_time_ns}: {exc}")
                continue
            out.put((key, payload, encoding, record.log_time_ns))
    except (RecordingError, ValueError) as exc:
        stats.error = str(exc)[:300]
        log.error("replay stopped: the recording is unreadable here", extra={"error": stats.error})
    finally:
        out.put(None)
