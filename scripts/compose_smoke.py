"""The compose smoke test's driver (scripts/compose-smoke.sh sets the host up and runs it with the venv's Python).

Builds every image of deploy/compose.yaml (+ the given override files), brings the twin cell up as the compose
project ``--project``, waits until every container is healthy, runs one pick-and-place episode over the
recorder's published HTTP port (the scripted expert; the episode is followed on the bus through the router's
published TLS port, as the ``demo`` identity), copies the episode's MCAP file out of the recorder's volume,
checks that it opens and holds every topic a twin episode has, then stops the cell and checks that every
container exited by itself within its grace period (exit code 0, not 137: no SIGKILL was needed).

It prints the steps on stderr and a report (wall times, image sizes, per-container stop times, the MCAP's
topics) as Markdown on stdout, and writes it as JSON to ``--report``. Exit status 0 when every check passed,
1 when one failed (the cell is taken down either way), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
#: what every twin episode's recording holds (topic-table names; ``camera.device``: each twin camera's stream)
REQUIRED_TOPICS = (
    "camera.device",
    "camera.frames",
    "cell.clock",
    "robot.info",
    "robot.state",
    "robot.chunk_request",
    "sim.scene",
    "sim.task",
    "policy.actions",
    "policy.observations",
    "episode.events",
)
SIGKILL_EXIT = 137


class SmokeFailure(Exception):
    """A check of the smoke test failed; the message says which and why."""


@dataclass
class Report:
    """What the smoke test measured (seconds of wall time, bytes)."""

    project: str
    files: list[str]
    python_image: str
    build_s: float = 0.0
    image_bytes: dict[str, int] = field(default_factory=dict)
    up_to_healthy_s: float = 0.0
    episode: dict[str, Any] = field(default_factory=dict)
    mcap_topics: dict[str, int] = field(default_factory=dict)
    mcap_bytes: int = 0
    stop_s: float = 0.0
    grace_s: float = 0.0
    stops: dict[str, dict[str, Any]] = field(default_factory=dict)
    down_s: float = 0.0
    passed: bool = False
    failure: str | None = None


def say(text: str) -> None:
    sys.stderr.write(f"compose-smoke: {text}\n")
    sys.stderr.flush()


class Compose:
    """``docker compose`` for one project and set of files (run from the repository root)."""

    def __init__(self, project: str, files: Sequence[str], env: dict[str, str]) -> None:
        self.base = ["docker", "compose", "-p", project]
        for name in files:
            self.base += ["-f", name]
        self.env = env

    def run(self, *args: str, capture: bool = False, timeout_s: float = 3600) -> str:
        """Run one compose command; raises :class:`SmokeFailure` with its output's tail when it fails. Not
        captured, its output goes to stderr (stdout is the report's)."""
        done = subprocess.run(
            [*self.base, *args], cwd=REPO, env=self.env, text=True, timeout=timeout_s,
            stdout=subprocess.PIPE if capture else sys.stderr, stderr=subprocess.PIPE if capture else None,
        )  # fmt: skip
        if done.returncode != 0:
            tail = (done.stderr or "")[-2000:] if capture else ""
            raise SmokeFailure(f"docker compose {' '.join(args)} exited {done.returncode}\n{tail}")
        return done.stdout or ""

    def containers(self) -> list[dict[str, Any]]:
        """``docker compose ps -a --format json``: one object per container (compose prints one per line)."""
        text = self.run("ps", "-a", "--format", "json", capture=True).strip()
        if text.startswith("["):
            rows: list[dict[str, Any]] = json.loads(text)
            return rows
        return [json.loads(line) for line in text.splitlines() if line.strip()]


def services_of(compose: Compose) -> list[str]:
    return compose.run("config", "--services", capture=True).split()


def inspect_images(compose: Compose, field: str) -> dict[str, str]:
    """``docker image inspect -f FIELD`` of each service's image (services whose image does not exist yet
    are left out)."""
    config = json.loads(compose.run("config", "--format", "json", capture=True))
    found: dict[str, str] = {}
    for name, service in config["services"].items():
        done = subprocess.run(["docker", "image", "inspect", "-f", field, service.get("image", "")],
                              capture_output=True, text=True, check=False)  # fmt: skip
        if done.returncode == 0:
            found[name] = done.stdout.strip()
    return found


def image_sizes(compose: Compose) -> dict[str, int]:
    """Bytes per built image (the images the cell's services run)."""
    return {name: int(size) for name, size in inspect_images(compose, "{{.Size}}").items()}


def remove_superseded(before: dict[str, str], after: dict[str, str]) -> None:
    """Remove the images a rebuild replaced (their tags moved to the new ones), so that repeated runs do not
    fill the disk; an image still used elsewhere stays (docker refuses, which is fine)."""
    for old in set(before.values()) - set(after.values()):
        subprocess.run(["docker", "image", "rm", old], capture_output=True, check=False)


def wait_healthy(compose: Compose, timeout_s: float) -> float:
    """Seconds until every container reports healthy; raises :class:`SmokeFailure` (with the logs) if not."""
    start = time.monotonic()
    expected = set(services_of(compose))
    last: dict[str, str] = {}
    while time.monotonic() - start < timeout_s:
        last = {c["Service"]: f"{c['State']}/{c.get('Health') or '-'}" for c in compose.containers()}
        if set(last) >= expected and all(v == "running/healthy" for v in last.values()):
            return time.monotonic() - start
        if any(v.startswith(("exited", "dead")) for v in last.values()):
            break
        time.sleep(1.0)
    logs = compose.run("logs", "--no-color", "--tail", "40", capture=True)
    raise SmokeFailure(f"not every container became healthy within {timeout_s:.0f} s: {last}\n{logs[-6000:]}")


def run_episode(secrets: Path, cell: str, seed: int, timeout_s: float) -> dict[str, Any]:
    """One episode through the recorder's published port, followed on the bus as the ``demo`` identity."""
    from vlacell.core.bus import Bus
    from vlacell.core.settings import BusSettings, ZenohMode
    from vlacell.tools import demo

    async def once() -> dict[str, Any]:
        settings = BusSettings(mode=ZenohMode.CLIENT, connect=("tls/127.0.0.1:7447",), credentials=secrets,
                               multicast_scouting=False, shared_memory=False)  # fmt: skip
        bus = Bus(settings, cell=cell, service="demo")
        await bus.open()
        try:
            result = await demo.run_episode(bus, "http://127.0.0.1:8004", 0, seed, timeout_s)
        finally:
            await bus.close()
        return asdict(result)

    with contextlib.redirect_stdout(sys.stderr):  # the demo's progress lines; stdout is the report's
        return asyncio.run(once())


def check_recording(
    compose: Compose, episode: dict[str, Any], cell: str, token: str, work: Path
) -> tuple[dict[str, int], int]:
    """Copy the episode's file out of the recorder's volume, compare it with the HTTP download, open it and
    check its topics. Returns (messages per topic name, bytes)."""
    from vlacell.contracts.topics import TOPICS, key_matches
    from vlacell.mcap.reader import open_episode

    local = work / episode["file"]
    compose.run("cp", f"recorder:/var/lib/vlacell/recordings/{episode['file']}", str(local))
    request = urllib.request.Request(f"http://127.0.0.1:8004/episodes/{episode['episode_id']}/mcap",
                                     headers={"authorization": f"Bearer {token}"})  # fmt: skip
    with urllib.request.urlopen(request, timeout=60) as response:  # noqa: S310 - a fixed local URL
        downloaded = response.read()
    if hashlib.sha256(downloaded).digest() != hashlib.sha256(local.read_bytes()).digest():
        raise SmokeFailure("the file in the recorder's volume differs from its HTTP download")
    recording = open_episode(local)
    by_name: dict[str, int] = {}
    for key, count in recording.topics().items():
        names = [name for name, topic in TOPICS.items() if key_matches(topic.pattern(cell), key)]
        label = names[0] if names else key
        by_name[label] = by_name.get(label, 0) + count
    missing = [name for name in REQUIRED_TOPICS if not by_name.get(name)]
    if missing:
        raise SmokeFailure(f"the recording lacks {missing}; it holds {by_name}")
    return by_name, local.stat().st_size


def stop_and_check(compose: Compose, grace_s: float) -> tuple[float, dict[str, dict[str, Any]]]:
    """``docker compose stop`` (SIGTERM, then SIGKILL after ``grace_s``): every container must have exited
    by itself, within the grace period. Returns (wall seconds, per container: exit code, seconds to exit)."""
    start_wall = datetime.now().astimezone()
    start = time.monotonic()
    compose.run("stop", "--timeout", str(int(grace_s)))
    took = time.monotonic() - start
    stops: dict[str, dict[str, Any]] = {}
    for container in compose.containers():
        state = json.loads(subprocess.run(["docker", "inspect", "-f", "{{json .State}}", container["ID"]],
                                          capture_output=True, text=True, check=True).stdout)  # fmt: skip
        finished = datetime.fromisoformat(re.sub(r"(\.\d{6})\d+", r"\1", state["FinishedAt"]))
        stops[container["Service"]] = {
            "exit_code": state["ExitCode"],
            "oom_killed": state["OOMKilled"],
            "seconds_to_exit": round((finished - start_wall).total_seconds(), 2),
        }
    killed = {
        n: s for n, s in stops.items() if s["exit_code"] == SIGKILL_EXIT or s["seconds_to_exit"] >= grace_s
    }
    failed = {n: s for n, s in stops.items() if s["exit_code"] != 0}
    if killed or failed:
        raise SmokeFailure(f"containers that needed SIGKILL or exited with an error: {killed or failed}")
    return took, stops


def markdown(report: Report) -> str:
    mb = {name: f"{size / 1e6:.0f} MB" for name, size in sorted(report.image_bytes.items())}
    lines = [
        f"## compose smoke: {'PASSED' if report.passed else 'FAILED'}",
        "",
        f"- files: {', '.join(report.files)}; base image {report.python_image}",
        f"- build (all images): {report.build_s:.0f} s",
        f"- up to every container healthy: {report.up_to_healthy_s:.1f} s",
    ]
    if report.episode:
        e = report.episode
        lines.append(f"- episode {e['episode_id']}: {e['outcome']}, {e['duration_s']:.1f} s ({e['task']})")
    if report.mcap_topics:
        topics = ", ".join(f"{k} {v}" for k, v in sorted(report.mcap_topics.items()))
        lines.append(f"- recording: {report.mcap_bytes / 1e6:.1f} MB, messages per topic: {topics}")
    if report.stops:
        slowest = max(s["seconds_to_exit"] for s in report.stops.values())
        lines.append(f"- stop: {report.stop_s:.1f} s for all, slowest container {slowest:.2f} s "
                     f"(grace {report.grace_s:.0f} s), exit codes "
                     + ", ".join(f"{n} {s['exit_code']}" for n, s in sorted(report.stops.items())))  # fmt: skip
    lines.append(f"- down: {report.down_s:.1f} s")
    lines += ["", "| image | size |", "|---|---|", *(f"| {n} | {s} |" for n, s in mb.items())]
    if report.failure:
        lines += ["", "FAILURE:", "", "```", report.failure[-4000:], "```"]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="compose_smoke.py", description=__doc__.splitlines()[0])
    parser.add_argument("--file", "-f", action="append", default=[], help="compose files (repeatable)")
    parser.add_argument("--project", default="vlacell-smoke")
    parser.add_argument("--secrets", type=Path, required=True, help="credentials of `vlacell security init`")
    parser.add_argument("--report", type=Path, default=Path("compose-smoke.json"))
    parser.add_argument("--seed", type=int, default=0, help="the episode's scenario")
    parser.add_argument("--episode-timeout-s", type=float, default=120.0)
    parser.add_argument("--healthy-timeout-s", type=float, default=300.0)
    parser.add_argument("--grace-s", type=float, default=10.0, help="the services' stop_grace_period")
    parser.add_argument("--no-build", action="store_true", help="use the images as they are")
    args = parser.parse_args(argv)
    files = args.file or ["deploy/compose.yaml"]
    env = {**os.environ, "VLACELL_SECRETS_DIR": str(args.secrets.resolve())}
    token = (args.secrets / "http_token").read_text().strip()
    os.environ["VLACELL_HTTP_TOKEN_FILE"] = str(args.secrets / "http_token")
    compose = Compose(args.project, files, env)
    report = Report(args.project, files, env.get("VLACELL_PYTHON_IMAGE", "python:3.12-slim-bookworm"),
                    grace_s=args.grace_s)  # fmt: skip
    up = False
    try:
        if not args.no_build:
            say("building every image")
            before = inspect_images(compose, "{{.Id}}")
            start = time.monotonic()
            compose.run("build")
            report.build_s = time.monotonic() - start
            remove_superseded(before, inspect_images(compose, "{{.Id}}"))
        report.image_bytes = image_sizes(compose)
        say("docker compose up -d")
        compose.run("up", "-d", "--no-build")
        up = True
        report.up_to_healthy_s = wait_healthy(compose, args.healthy_timeout_s)
        say(f"every container healthy after {report.up_to_healthy_s:.1f} s; one episode")
        cell = env.get("VLACELL_CELL", "default")
        report.episode = run_episode(args.secrets, cell, args.seed, args.episode_timeout_s)
        if report.episode["outcome"] != "success":
            raise SmokeFailure(f"the episode failed: {report.episode}")
        with tempfile.TemporaryDirectory() as work:
            report.mcap_topics, report.mcap_bytes = check_recording(
                compose, report.episode, cell, token, Path(work)
            )
        say("stopping the cell")
        report.stop_s, report.stops = stop_and_check(compose, args.grace_s)
        report.passed = True
    except (SmokeFailure, OSError, subprocess.SubprocessError, ValueError) as exc:
        report.failure = f"{type(exc).__name__}: {exc}"
        say(report.failure)
    finally:
        if up:
            start = time.monotonic()
            try:
                compose.run("down", "--volumes", "--timeout", str(int(args.grace_s)))
            except SmokeFailure as exc:
                report.passed, report.failure = False, report.failure or str(exc)
            report.down_s = time.monotonic() - start
        args.report.write_text(json.dumps(asdict(report), indent=2) + "\n")
        sys.stdout.write(markdown(report))
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
