"""The ``vlacell`` command: one entry point, a subcommand per service and per tool.

Subcommands are imported only when run, so ``vlacell --help`` stays fast and a service's heavy extras
(torch, mujoco) load only in the process that needs them. Each subcommand parses its own arguments
(``vlacell <command> --help``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    """A subcommand: ``module:function`` taking the remaining argv and returning an exit status."""

    target: str
    help: str

    def load(self) -> Callable[[Sequence[str]], int]:
        module, _, func = self.target.partition(":")
        entry: Callable[[Sequence[str]], int] = getattr(importlib.import_module(module), func)
        return entry


def say(text: str, *, err: bool = False, end: str = "\n") -> None:
    """A tool's output line (tools report to the user; services log): stdout, or stderr with ``err``; flushed.
    ``end=""`` for a status line redrawn in place (after a ``\r``)."""
    stream = sys.stderr if err else sys.stdout
    stream.write(text + end)
    stream.flush()


COMMANDS: dict[str, Command] = {
    "bus-check": Command(
        "vlacell.tools.buscheck:main",
        "round-trip typed messages through Zenoh via an echo service; report latency",
    ),
    "camera": Command(
        "vlacell.camera.main:main", "run the camera service (edge aggregation into synchronised frame sets)"
    ),
    "collect": Command(
        "vlacell.tools.collection.cli:main",
        "record demonstrations with the scripted expert on the twin (a distribution of scenes, resumable)",
    ),
    "demo": Command(
        "vlacell.tools.demo:main",
        "the main job: the cell on the twin, N pick-and-place episodes, MCAP + dataset",
    ),
    "eval": Command(
        "vlacell.tools.evaluation.cli:main",
        "score a policy on the twin: the reference's test plan T1-T9 (or any suite), with a report",
    ),
    "learning-curve": Command(
        "vlacell.tools.evaluation.curve:main",
        "evaluate every checkpoint of a training run on a suite; place rate vs steps (JSON + PNG)",
    ),
    "echo": Command("vlacell.tools.echo:main", "serve the echo service (answers diag/ping) for link checks"),
    "policy": Command(
        "vlacell.policy.main:main",
        "run the policy service (LeRobot checkpoint or scripted expert) producing action chunks",
    ),
    "recorder": Command(
        "vlacell.recorder.main:main", "run the recorder service (MCAP episodes over HTTP, crash-safe)"
    ),
    "security": Command(
        "vlacell.tools.security:main", "make the cell's credentials (security init DIR: the HTTP token)"
    ),
    "teleop": Command(
        "vlacell.tools.teleop:main", "drive the arm from a terminal's keyboard (no browser), with a deadman"
    ),
    "console": Command(
        "vlacell.console.main:main",
        "serve the operator console: a web page to watch the cell, teleoperate, record episodes, stop the arm",
    ),
    "episode": Command(
        "vlacell.tools.episode:episode_main", "start, stop and list episodes (recorder HTTP API)"
    ),
    "mcap": Command("vlacell.tools.mcap_cmd:main", "inspect or recover MCAP files (info, recover)"),
    "replay": Command(
        "vlacell.tools.replay_cmd:main",
        "republish an MCAP recording onto the bus (timing, rate, loop, evaluation)",
    ),
    "export": Command("vlacell.dataset.export:main", "export MCAP episodes as a LeRobot dataset (v3)"),
    "robot": Command("vlacell.robot.main:main", "run the robot service (MuJoCo twin or a real UR over RTDE)"),
    "router": Command("vlacell.tools.router:main", "run a Zenoh router (a Python session in router mode)"),
    "status": Command("vlacell.tools.status:main", "is the cell up? each service's /readyz and bus presence"),
    "up": Command(
        "vlacell.tools.up:main", "run the whole cell on this machine (twin, embedded network) until Ctrl-C"
    ),
    "train": Command(
        "vlacell.tools.train:main",
        "train ACT or SmolVLA on an exported dataset with lerobot-train, offline (prints the command)",
    ),
    "topics": Command("vlacell.tools.topics:main", "print the topic table: key expressions, messages, QoS"),
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vlacell",
        description="vlacell: a robot cell for small vision-language-action models, as Zenoh services.",
        epilog="Run 'vlacell <command> --help' for a command's own options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name, command in COMMANDS.items():
        sub.add_parser(name, help=command.help, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch to a subcommand; returns its exit status (2 for a usage error)."""
    from vlacell.core.lifecycle import normal_scheduling  # light: os, ctypes, signal

    normal_scheduling()  # never inherit a real-time policy from whoever started this process
    args = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    if not args or args[0] not in COMMANDS:
        parser.parse_args(args)  # prints help or the usage error and exits
        return 2
    return COMMANDS[args[0]].load()(args[1:])


if __name__ == "__main__":
    sys.exit(main())
