"""``vlacell demo``: the main job. Bring the cell up on the twin, run N pick-and-place episodes through the
recorder's HTTP API, print a table of outcomes, export the successful episodes as a LeRobot dataset.

Each episode draws a scenario from ``--seed + i`` (cube colour and place, box colour, shape and place, start
pose), names it in the task prompt ("Pick up the red cube and put it in the blue box."), starts the episode
over HTTP (the robot resets the twin to that scenario), follows ``sim.task`` until the cube rests in the box or
``--episode-timeout-s`` passes, and stops the episode with outcome success or failure. Everything lands in
``--out``: ``recordings/`` (one MCAP per episode), ``dataset/`` (LeRobot v3), ``logs/`` (one per service),
``summary.json``. Exit status 0 when every episode succeeded and the export worked, 1 otherwise.

The cell runs on the secure path by default (``vlacell up --secure``): a router with mutual TLS and the topic
table's access control, each service and this tool under its own certificate, every control plane behind the
token; the credentials are made in ``--out``/credentials on first use. ``--plain``: the peer network of
``vlacell up`` instead.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from vlacell.contracts.messages import TaskStatus
from vlacell.contracts.scenario import Scenario
from vlacell.contracts.topics import SIM_SCENE, SIM_TASK
from vlacell.core.bus import Bus
from vlacell.tools.cli import say
from vlacell.tools.episode import ApiError, call
from vlacell.tools.launch import Cell, CellError
from vlacell.tools.stopping import stop_like_ctrl_c
from vlacell.tools.up import add_cell_arguments, plan_from


@dataclass
class EpisodeResult:
    """One demo episode: what was asked and what happened (seconds from the episode's start)."""

    index: int
    episode_id: str
    task: str
    picked_s: float | None
    placed_s: float | None
    duration_s: float
    file: str
    outcome: str


def task_for(scenario: Scenario) -> str:
    """The prompt naming the scenario's (first) cube and its box (as it looks: "cardboard" has no colour)."""
    return scenario.prompt()


async def run_episode(bus: Bus, recorder_url: str, index: int, seed: int, timeout_s: float) -> EpisodeResult:
    """Start one episode over HTTP, follow ``sim.task`` until the cube is in the box or time is up, stop it."""
    scenario = Scenario.random(seed)
    color = scenario.cubes[0].color
    task = task_for(scenario)
    say(f"episode {index + 1}: {task}")
    status = bus.subscribe(SIM_TASK)
    scene = bus.subscribe(SIM_SCENE)
    body = {"task": task, "scenario": scenario.model_dump(mode="json"), "tags": ["demo"]}
    info = await asyncio.to_thread(call, f"{recorder_url}/episodes", "POST", body)
    start = time.monotonic()
    picked = placed = None
    try:
        while (await asyncio.wait_for(scene.get(), 15.0)).message.scenario_seed != seed:
            pass  # the twin's scene before its reset to this episode's scenario
        while status.get_nowait() is not None:
            pass
        while time.monotonic() - start < timeout_s:
            try:
                message: TaskStatus = (await asyncio.wait_for(status.get(), 5.0)).message
            except TimeoutError:
                continue
            now = time.monotonic() - start
            if picked is None and message.grasped.get(color):
                picked = now
                say(f"  episode {index + 1}: picked the {color} cube after {now:.1f} s")
            if message.in_box.get(color):
                placed = now
                break
    finally:
        status.close()
        scene.close()
    outcome = "success" if placed is not None else "failure"
    notes = f"placed after {placed:.1f} s" if placed is not None else f"not placed within {timeout_s:.0f} s"
    done = await asyncio.to_thread(call, f"{recorder_url}/episodes/{info['id']}/stop", "POST",
                                   {"outcome": outcome, "notes": notes})  # fmt: skip
    return EpisodeResult(
        index + 1, info["id"], task, picked, placed, done["duration_s"], done["file"], outcome
    )


async def run_episodes(cell: Cell, args: argparse.Namespace) -> list[EpisodeResult]:
    bus = Bus(cell.bus_settings(), cell=cell.plan.cell, service="demo")
    await bus.open()
    results = []
    try:
        await bus.wait_for_service("robot", timeout_s=30)
        probe = bus.subscribe(SIM_SCENE)
        await asyncio.wait_for(probe.get(), 30)  # the twin's streams reach this process: routing is up
        probe.close()
        url = cell.launched["recorder"].url
        for i in range(args.episodes):
            result = await run_episode(bus, url, i, args.seed + i, args.episode_timeout_s)
            verdict = f"placed after {result.placed_s:.1f} s" if result.placed_s is not None else "NOT placed"
            say(f"  episode {i + 1}: {result.outcome} ({verdict}), {result.file}")
            results.append(result)
    finally:
        await bus.close()
    return results


def table(results: list[EpisodeResult]) -> str:
    def s(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    lines = ["| # | task | pick s | place s | duration s | outcome |", "|---|---|---|---|---|---|"]
    lines += [f"| {r.index} | {r.task} | {s(r.picked_s)} | {s(r.placed_s)} | {r.duration_s:.1f} | {r.outcome} |"
              for r in results]  # fmt: skip
    ok = sum(r.outcome == "success" for r in results)
    lines.append(f"\n{ok}/{len(results)} episodes succeeded")
    return "\n".join(lines)


def export(results: list[EpisodeResult], recordings: Path, dataset: Path) -> int:
    """Export the successful episodes with ``vlacell export``; its exit status."""
    files = [str(recordings / r.file) for r in results if r.outcome == "success"]
    if not files:
        say("no successful episode to export", err=True)
        return 1
    try:
        from vlacell.dataset.export import main as export_main
    except ImportError as exc:
        say(f"dataset export needs LeRobot (the policy extra: ./scripts/setup.sh all): {exc}", err=True)
        return 1
    return export_main([*files, "--to", str(dataset), "--overwrite"])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vlacell demo", description=__doc__.split("\n")[0])
    add_cell_arguments(parser)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="episode i uses the scenario drawn from seed + i")
    parser.add_argument("--episode-timeout-s", type=float, default=90.0)
    parser.add_argument("--out", type=Path, default=Path("vlacell-demo"))
    parser.add_argument("--no-export", action="store_true")
    parser.add_argument("--plain", action="store_true",
                        help="the plain peer network on loopback instead of the secure cell (the default: "
                             "mutual TLS, the router's access control and the HTTP token, with credentials "
                             "made in OUT/credentials unless --secure names a directory)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    if args.plain and args.secure is not None:
        parser.error("--plain and --secure contradict each other")
    out: Path = args.out.resolve()
    if not args.plain and args.secure is None:
        args.secure = out / "credentials"
    recordings, dataset = out / "recordings", out / "dataset"
    cell = Cell(plan_from(args, log_dir=out / "logs", recordings_dir=recordings, fixed_ports=False))
    started = time.monotonic()
    results: list[EpisodeResult] = []
    stop_like_ctrl_c()
    try:
        cell.start()
        say(f"bringing the cell up ({', '.join(cell.launched)}; logs in {out / 'logs'}) ...")
        cell.wait_ready(args.ready_timeout_s)
        say(f"cell up in {time.monotonic() - started:.1f} s")
        results = asyncio.run(run_episodes(cell, args))
    except (CellError, ApiError, OSError) as exc:
        say(f"demo failed: {exc}", err=True)
        return 1
    except KeyboardInterrupt:
        say("demo interrupted: the cell is stopped", err=True)
        return 130
    finally:
        codes = cell.stop()
    say("\n" + table(results))
    status = 0 if all(r.outcome == "success" for r in results) else 1
    exported = None
    if not args.no_export:
        say(f"\nexporting the successful episodes to {dataset} ...")
        exported = export(results, recordings, dataset)
        status = status or exported
    summary: dict[str, Any] = {"episodes": [asdict(r) for r in results], "exit_codes": codes,
                               "wall_s": time.monotonic() - started, "export_status": exported}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    say(f"\nrecordings: {recordings}\ndataset:    {dataset if exported == 0 else '(not exported)'}\n"
          f"logs:       {out / 'logs'}\nsummary:    {out / 'summary.json'}")  # fmt: skip
    return status
