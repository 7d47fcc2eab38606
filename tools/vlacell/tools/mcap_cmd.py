"""``vlacell mcap info FILE``, ``vlacell mcap latency FILE`` and ``vlacell mcap recover FILE``.

``info`` describes the file: profile and library, whether it is whole, its channels (topic, message encoding,
schema name and encoding, message count, vlacell role), the log-time range, attachments, metadata and every
damaged record. Exit 0 for a whole and sound file, 1 for a cut or damaged one (what is readable is still
shown), 2 for a file that is missing or not MCAP.

``latency`` follows every action chunk of a vlacell recording from its camera capture to the first motor
command stage by stage (:mod:`vlacell.tools.latency`): a table of p50 / p90 / p99 / mean, ``--json``, ``--png``.

``recover`` writes the sound part of a cut or damaged file as a whole one (:func:`vlacell.mcap.recover.recover`):
next to it as ``<stem>.recovered.mcap`` unless ``--out`` or ``--in-place`` says otherwise; a sound file is
never touched. Exit 0 when recovered or when there was nothing to recover, 1 when the copy cannot be written
(or exists), 2 for a missing or non-MCAP file or bad arguments.

Tools, not services: they print their results (one line per fact; errors as one line on stderr).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from vlacell.contracts.messages import ActionChunk, FrameSet, RobotState
from vlacell.mcap.completeness import COMPLETENESS_METADATA, from_metadata
from vlacell.mcap.reader import EpisodeFile, RecordingError, open_episode
from vlacell.mcap.recover import recover
from vlacell.tools.cli import say

#: metadata values longer than this are shortened in ``info``
_VALUE_CHARS = 80


def _when(ns: int) -> str:
    """A log time as ns and, where it is a plausible wall-clock time, UTC."""
    if ns < 10**15:  # before 1970-01-12: a relative clock, not a date
        return f"{ns} ns"
    return f"{ns} ns ({datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec='milliseconds')})"


def info_lines(episode: EpisodeFile) -> list[str]:
    """What ``vlacell mcap info`` prints for ``episode`` (without the exit status)."""
    scan = episode.scan
    state = "whole and sound" if scan.sound else scan.reason
    if scan.sound and not scan.has_summary:
        state += " (no summary section)"
    lines = [
        f"{episode.path}: MCAP, {scan.size} bytes, profile {scan.profile!r}, library {scan.library!r}",
        f"  state: {state}",
    ]
    channels = episode.channels()
    total = sum(c.count for c in channels)
    if total:
        lines.append(f"  messages: {total} on {len(channels)} channel(s), log time {_when(episode.start_ns)} to "
                     f"{_when(episode.end_ns)} ({episode.duration_ns / 1e9:.3f} s)")  # fmt: skip
    else:
        lines.append(f"  messages: none ({len(channels)} channel(s) declared)")
    if channels:
        lines.append(f"  {'count':>8}  topic  [message encoding; schema (schema encoding); role]")
    for c in channels:
        schema = f"{c.schema_name or '-'} ({c.schema_encoding or 'none'})"
        role = f"; {c.role}" if c.role else ""
        lines.append(f"  {c.count:>8}  {c.topic}  [{c.message_encoding or '-'}; {schema}{role}]")
    for a in scan.attachments:
        crc = {None: "no CRC", True: "CRC ok", False: "CRC MISMATCH"}[a.crc_ok]
        lines.append(
            f"  attachment {a.name!r}: {a.media_type or '-'}, {a.size} bytes, log time {a.log_time_ns}, {crc}"
        )
    for record in scan.metadata:
        if record.name == COMPLETENESS_METADATA:
            try:
                lines.append(f"  completeness: {from_metadata(dict(record.metadata)).summary()}")
            except ValueError as exc:
                lines.append(f"  completeness: unreadable ({exc})")
            continue
        shown = ", ".join(f"{k}={v[:_VALUE_CHARS]}" for k, v in record.metadata.items() if k != "settings")
        lines.append(f"  metadata {record.name}: {shown}")
    if scan.vlacell and not any(r.name == COMPLETENESS_METADATA for r in scan.metadata):
        lines.append("  completeness: not recorded (an older or unfinished file)")
    lines += [f"  damage at byte {d.offset}: {d.what}" for d in scan.damage]
    if scan.stop:
        lines.append(f"  cut: {scan.stop}; readable up to byte {scan.valid_end}")
    return lines


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vlacell mcap", description="inspect or recover MCAP recordings")
    sub = parser.add_subparsers(dest="action", required=True)
    info = sub.add_parser("info", help="channels, schemas, counts, time range, attachments, metadata, damage")
    info.add_argument("file", type=Path)
    lat = sub.add_parser("latency", help="capture -> first motor command per chunk, stage by stage")
    lat.add_argument("file", type=Path)
    lat.add_argument("--png", type=Path, help="also draw the chain of every chunk (needs matplotlib)")
    lat.add_argument("--json", action="store_true", help="the figures and every chunk's chain as JSON")
    rec = sub.add_parser("recover", help="write the sound part of a cut or damaged file as a whole file")
    rec.add_argument("file", type=Path)
    where = rec.add_mutually_exclusive_group()
    where.add_argument(
        "--out", type=Path, help="the recovered file (default: <stem>.recovered.mcap beside it)"
    )
    where.add_argument(
        "--in-place", action="store_true", help="replace the damaged file with the recovered one"
    )
    rec.add_argument("--keep-original", action="store_true",
                     help="with --in-place: keep the damaged file as <name>.corrupt")  # fmt: skip
    rec.add_argument("--force", action="store_true", help="overwrite an existing recovered file")
    return parser


def _latency(args: argparse.Namespace) -> int:
    """``latency``: follow every chunk of the file (see :mod:`vlacell.tools.latency`). Raises
    :class:`RecordingError` for an unreadable file."""
    from vlacell.tools import latency

    episode = open_episode(args.file)
    keys = {k for k, schema in episode.key_schemas().items()
            if schema in (FrameSet.SCHEMA, ActionChunk.SCHEMA, RobotState.SCHEMA)}  # fmt: skip
    report = latency.chains(r.message for r in episode.iter_messages(keys) if r.message is not None)
    if args.json:
        say(latency.report_json(report))
    else:
        for line in latency.table(report):
            say(line)
    if not report.chains:
        say(f"error: no chunk of {args.file} could be followed from capture to an applied step", err=True)
        return 1
    if args.png is not None:
        try:
            latency.timeline_png(report, args.png)
        except ImportError as exc:
            say(f"error: --png needs matplotlib (the eval extra): {exc}", err=True)
            return 1
        except OSError as exc:
            say(f"error: cannot write {args.png}: {exc}", err=True)
            return 1
        if not args.json:
            say(f"timeline: {args.png}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """See the module docstring."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.action == "recover" and args.keep_original and not args.in_place:
        say("error: --keep-original needs --in-place (otherwise the original is left as it is)", err=True)
        return 2
    try:
        if args.action == "info":
            episode = open_episode(args.file)
            for line in info_lines(episode):
                say(line)
            return 0 if episode.scan.sound else 1
        if args.action == "latency":
            return _latency(args)
        report = recover(args.file, args.out, in_place=args.in_place, keep_original=args.keep_original,
                         overwrite=args.force)  # fmt: skip
    except RecordingError as exc:
        say(f"error: {exc}", err=True)
        return 2
    except FileExistsError as exc:
        say(f"error: {exc}", err=True)
        return 1
    except OSError as exc:
        say(f"error: cannot write the recovered file: {exc}", err=True)
        return 1
    if not report.recovered:
        say(f"{args.file}: {report.reason}; left as it is")
        return 0
    kept = f"; original kept as {report.kept}" if report.kept else ""
    dropped = f"; dropped {report.dropped} damaged record(s)" if report.dropped else ""
    say(f"{args.file} -> {report.dst}: kept {report.messages} messages ({report.records} records) in "
        f"{report.chunks} chunk(s) and {report.attachments} attachment(s){dropped}; the original: "
        f"{report.reason}{kept}")  # fmt: skip
    return 0
