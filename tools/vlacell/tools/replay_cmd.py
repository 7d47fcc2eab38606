"""``vlacell replay``: republish a recording onto the bus (:mod:`vlacell.tools.replay`) or evaluate the running
policy service on it (``--evaluate``, :mod:`vlacell.tools.evaluate`).

Exit status: 0 when every message of the file was replayed; 1 when the file is unreadable, holds no messages,
is cut or damaged, a payload was refused, reading stopped early, or the evaluation failed (one ``error:`` line
on stderr says which, after the summary line); 2 for bad arguments, including foreign topics without
``--map``. What the file is like is checked before the bus is opened."""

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
from vlacell.tools.replay import ReplaySettings, ReplayStats, filter_patterns, parse_maps, plan_routes, replay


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
    parser.add_argument("--map", action="append", default=[], metavar="SRC=KEY",
                        help="replay recorded topic SRC on KEY (a topic name such as robot.state, or a key below "
                        "the cell); repeatable; needed for topics that are not vlacell keys")  # fmt: skip
    parser.add_argument("--skip-unmapped", action="store_true",
                        help="leave out topics that are not vlacell keys and have no --map")  # fmt: skip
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


def file_problems(episode: EpisodeFile) -> list[str]:
    """What makes replaying ``episode`` partial: a cut, damaged records (empty for a sound file)."""
    scan = episode.scan
    problems = []
    if scan.stop:
        problems.append(f"the file is cut ({scan.stop}): recover it with `vlacell mcap recover`")
    if scan.damage:
        problems.append(f"{len(scan.damage)} damaged record(s) skipped (first: {scan.damage[0].what})")
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (see the module docstring for the exit status)."""
    parser = _parser()
    args, rest = parser.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    settings = load_settings(ReplaySettings, rest, "vlacell replay")
    configure_logging(settings.log_level, settings.log_format)
    try:
        episode = open_episode(args.file)
    except RecordingError as exc:
        say(f"error: {exc}", err=True)
        return 1
    try:
        maps = parse_maps(settings.cell, args.map)
        routes, unmapped = plan_routes(
            episode.topics(), settings.cell, maps, skip_unmapped=args.skip_unmapped
        )
    except ValueError as exc:  # RouteError included
        say(f"error: {args.file}: {exc}", err=True)
        return 2
    if args.evaluate:  # it checks the file has what it needs before it opens the bus
        return asyncio.run(run_evaluation(episode, routes, settings, args, file_problems(episode)))
    if not any(episode.topics().get(t, 0) for t in routes):
        what = "no messages" if not sum(episode.topics().values()) else "no messages on the topics replayed"
        say(f"error: {args.file}: {what}; nothing to replay ({episode.scan.reason})", err=True)
        return 1
    keep = KeyFilter(filter_patterns(settings.cell, args.topics) or [cell_pattern(settings.cell)],
                     filter_patterns(settings.cell, args.exclude))  # fmt: skip
    return asyncio.run(_run(episode, routes, unmapped, settings, args, keep))


async def _run(
    episode: EpisodeFile,
    routes: dict[str, str],
    unmapped: list[str],
    settings: ReplaySettings,
    args: argparse.Namespace,
    keep: KeyFilter,
) -> int:
    bus = Bus(settings.bus, cell=settings.cell, service="replay")
    await bus.open()
    try:
        duration = episode.duration_ns / 1e9
        say(f"replaying {args.file} ({duration:.1f} s, {sum(episode.topics().values())} messages) into cell "
              f"{settings.cell!r} at {'max speed' if args.max else f'{args.rate:g}x'}", err=True)  # fmt: skip
        stats = await replay(episode, bus, rate=None if args.max else args.rate, routes=routes, keep=keep,
                             start_offset_s=args.start_offset_s, loop=args.loop)  # fmt: skip
    except KeyboardInterrupt:
        return 0
    finally:
        await bus.close()
    return report(stats, args, unmapped, file_problems(episode))


def report(stats: ReplayStats, args: argparse.Namespace, unmapped: list[str], problems: list[str]) -> int:
    """Print the summary line (and an ``error:`` line for a partial replay); return the exit status."""
    late = sorted(stats.lateness_s)
    p99 = f", lateness p99 {late[int(0.99 * (len(late) - 1))] * 1e3:.2f} ms" if late else ""
    left = f"; {len(unmapped)} unmapped topic(s) left out" if unmapped else ""
    say(f"sent {stats.total} messages on {len(stats.sent)} keys in {stats.elapsed_s:.2f} s "
          f"({stats.total / max(stats.elapsed_s, 1e-9):.0f} msg/s){p99}{left}")  # fmt: skip
    problems = list(problems)
    if stats.refused:
        reason = next(iter(stats.invalid_reason.values()))
        problems.append(
            f"{stats.refused} payload(s) refused on {len(stats.invalid)} key(s) (first: {reason})"
        )
    if stats.error:
        problems.append(f"reading stopped early: {stats.error}")
    if problems:
        say(f"error: partial replay of {args.file}: " + "; ".join(problems), err=True)
        return 1
    return 0
