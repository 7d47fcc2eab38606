"""``vlacell episode start|stop|list|show``: the recorder's HTTP API (files: :mod:`vlacell.tools.mcap_cmd`).

Tools, not services: they print their results. Exit status 0 on success, 1 when the recorder answers with an
error (its reason is printed), 2 for a usage error or an unreachable recorder.
"""

from __future__ import annotations

import argparse
import json
import os
import urllib.error
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vlacell.contracts.ports import local_url
from vlacell.tools.cli import say
from vlacell.tools.web import auth_headers, check_http_url

DEFAULT_URL = os.environ.get("VLACELL_RECORDER_URL", local_url("recorder"))


class ApiError(Exception):
    """The recorder answered with an error status: ``status`` and its ``detail``."""

    def __init__(self, status: int, body: dict[str, Any]) -> None:
        super().__init__(f"HTTP {status}: {body.get('detail', body)}")
        self.status = status
        self.body = body


def call(url: str, method: str = "GET", body: dict[str, Any] | None = None, timeout_s: float = 30.0) -> Any:
    """One JSON request. Raises :class:`ApiError` for an error status, ``OSError`` if unreachable,
    ``ValueError`` for a URL that is not ``http://`` or ``https://``."""
    check_http_url(url)
    data = json.dumps(body).encode() if body is not None else None
    headers = {"content-type": "application/json", **auth_headers()}
    request = urllib.request.Request(url, data=data, method=method, headers=headers)  # noqa: S310 - checked above
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:  # noqa: S310 - checked above
            return json.loads(response.read() or b"null")
    except urllib.error.HTTPError as exc:
        try:
            detail = json.loads(exc.read() or b"{}")
        except ValueError:
            detail = {"detail": exc.reason}
        raise ApiError(exc.code, detail if isinstance(detail, dict) else {"detail": detail}) from exc


def http_text(url: str, timeout_s: float = 10.0) -> str:
    """GET ``url`` as text (``/metrics``). Raises ``OSError`` if unreachable or for an error status,
    ``ValueError`` for a URL that is not ``http://`` or ``https://``."""
    check_http_url(url)
    with urllib.request.urlopen(url, timeout=timeout_s) as response:  # noqa: S310 - the scheme is checked
        return str(response.read().decode("utf-8", errors="replace"))


def _row(e: dict[str, Any]) -> str:
    duration = f"{e['duration_s']:.1f}" if e.get("duration_s") is not None else "-"
    count = sum(e.get("messages", {}).values())
    return (f"{e['id']:<26} {e['status']:<10} {e.get('outcome') or '-':<8} {duration:>7} {count:>8} "
            f"{e.get('file_size_bytes', 0) / 1e6:>8.1f}  {e['task'][:60]}")  # fmt: skip


def episode_main(argv: Sequence[str] | None = None) -> int:
    """``vlacell episode``: see the module docstring."""
    parser = argparse.ArgumentParser(prog="vlacell episode", description="control episodes on the recorder")
    parser.add_argument("--url", default=DEFAULT_URL, help="the recorder (env VLACELL_RECORDER_URL)")
    sub = parser.add_subparsers(dest="action", required=True)
    start = sub.add_parser("start", help="start an episode")
    start.add_argument("--task", required=True, help="the task prompt")
    start.add_argument("--seed", type=int, help="twin: reset to the scenario drawn from this seed")
    start.add_argument("--scenario", type=Path, help="twin: a JSON file with an explicit scenario")
    start.add_argument("--tag", action="append", default=[], help="repeatable")
    stop = sub.add_parser("stop", help="stop the running episode (or the one named)")
    stop.add_argument("id", nargs="?", help="default: the running one")
    stop.add_argument("--outcome", choices=["success", "failure", "aborted"], required=True)
    stop.add_argument("--notes", default="")
    sub.add_parser("list", help="every episode, newest first")
    show = sub.add_parser("show", help="one episode as JSON")
    show.add_argument("id")
    args = parser.parse_args(argv)
    base = args.url.rstrip("/")
    try:
        if args.action == "start":
            body: dict[str, Any] = {"task": args.task, "tags": args.tag}
            if args.seed is not None and args.scenario is not None:
                parser.error("give --seed or --scenario, not both")
            if args.seed is not None:
                body["scenario"] = {"random": {"seed": args.seed}}
            elif args.scenario is not None:
                body["scenario"] = json.loads(args.scenario.read_text())
            info = call(f"{base}/episodes", "POST", body)
            say(f"started {info['id']}: {info['task']}")
        elif args.action == "stop":
            episode_id = args.id or call(f"{base}/episodes")["running"]
            if not episode_id:
                say("no episode is running", err=True)
                return 1
            info = call(
                f"{base}/episodes/{episode_id}/stop", "POST", {"outcome": args.outcome, "notes": args.notes}
            )
            say(f"stopped {info['id']}: {info['outcome']}, {info['duration_s']:.1f} s, {info['file']}")
        elif args.action == "list":
            listing = call(f"{base}/episodes")
            say(f"{'id':<26} {'status':<10} {'outcome':<8} {'dur s':>7} {'msgs':>8} {'MB':>8}  task")
            for e in listing["episodes"]:
                say(_row(e))
        else:
            say(json.dumps(call(f"{base}/episodes/{args.id}"), indent=2))
    except ApiError as exc:
        say(f"recorder: {exc}", err=True)
        return 1
    except OSError as exc:
        say(f"cannot reach the recorder at {base}: {exc}", err=True)
        return 2
    return 0
