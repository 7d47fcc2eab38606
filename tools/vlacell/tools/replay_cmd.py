"""``vlacell replay``: republish a recording onto the bus (:mod:`vlacell.tools.replay`) or evaluate the running
policy service on it (``--evaluate``, :mod:`vlacell.tools.evaluate`)."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path

from vlacell.contracts.topics import KeyFilter, cell_pattern
from vlacell.core.bus import Bus
from vlacell.core.logs import configure_logging
from vlacell.core.settings import load_settings
from vlacell.mcap.reader import EpisodeFile, RecordingError, open_episode
from vlacell.tools.cli import say
from vlacell.tools.evaluate import run_evaluation
from vlacell.tools.replay import ReplaySettings, filter_patterns, replay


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
