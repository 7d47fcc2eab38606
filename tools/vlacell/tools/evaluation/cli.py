"""``vlacell eval``: run a suite (``paper``: the reference's T1-T9; ``smoke``: one trial per test; or a file)
through real cells on the twin and write the report.

    vlacell eval --suite smoke --out eval-smoke
    vlacell eval --suite paper --policy-path checkpoints/last/pretrained_model --out eval-paper
    vlacell eval --suite paper --out eval-paper --resume          # after Ctrl-C: the trials left
    vlacell eval --suite paper --only T1 --out e && vlacell eval --suite paper --out e --resume  # T1 first

``--out`` keeps the settings that decide a trial's outcome in ``eval.json`` (:data:`OUTCOME_KEYS`: the suite's
trials, the policy, the limits, the cameras, the robot's re-planning and chunk merging, exact or overlapping
lockstep); ``--resume`` with other settings is
refused, so one report never mixes two runs. ``--only`` may change between runs, and ``--parallel`` in lockstep.
A directory from before ``eval.json`` resumes with a warning (its trials' settings cannot be checked).

Exit status: 0 when every trial ran (whatever it scored), 1 when some could not run or a cell did not start,
2 for bad arguments, 130 when interrupted (the finished trials are kept; ``--resume`` goes on).
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import math
import os
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from vlacell.robot.executor import MergeStrategy
from vlacell.tools.cli import say
from vlacell.tools.evaluation.plan import Suite, SuiteError, load_suite
from vlacell.tools.evaluation.report import build, place_rate, write_report
from vlacell.tools.evaluation.runner import EvalError, EvalOptions, read_done, run_jobs
from vlacell.tools.stopping import stop_like_ctrl_c

#: the settings of ``eval.json`` that decide a trial's outcome: ``--resume`` refuses other values
OUTCOME_KEYS = ("suite", "trials_sha256", "policy", "seed", "trials_per_case", "time_limit_s", "camera_size",
                "lockstep", "lockstep_budget_ms", "resize_images", "chunk_request_threshold", "parallel",
                "merge_strategy", "lockstep_mode")  # fmt: skip
#: keys added to :data:`OUTCOME_KEYS` after eval.json existed: the value a directory without them ran with, from
#: its other settings (overlapping lockstep, or none when paced to wall time; the robot's default merge)
LATER_KEYS: dict[str, Callable[[dict[str, Any]], Any]] = {
    "merge_strategy": lambda before: None,
    "lockstep_mode": lambda before: "overlap" if before.get("lockstep", True) else None,
}
#: ``--lockstep-mode``: exact (every request holds the twin's time until its answer), or overlap
LOCKSTEP_MODES = ("exact", "overlap")
SETTINGS_FILE = "eval.json"


def outcome_settings(args: argparse.Namespace, suite: Suite) -> dict[str, Any]:
    """The :data:`OUTCOME_KEYS` of a parsed command line, as JSON values: a checkpoint as its absolute path, the
    suite's expanded trials as a digest (an edited suite file counts as another suite); ``None`` where a setting
    cannot change this run's outcome (the seed but for random actions, ``--resize-images`` without a checkpoint,
    ``--parallel`` in lockstep, where the twin's time waits for every cell)."""
    trials = json.dumps([t.model_dump(mode="json") for t in suite.trials], sort_keys=True)
    return {"suite": suite.spec.name, "trials_sha256": hashlib.sha256(trials.encode()).hexdigest(),
            "policy": str(args.policy_path.resolve()) if args.policy_path else args.policy,
            "seed": args.seed if args.policy_path is None and args.policy == "random" else None,
            "trials_per_case": args.trials_per_case, "time_limit_s": args.time_limit_s,
            "camera_size": list(args.camera_size) if args.camera_size else None, "lockstep": not args.no_lockstep,
            "lockstep_budget_ms": args.lockstep_budget_ms,
            "resize_images": args.resize_images if args.policy_path else None,
            "chunk_request_threshold": args.chunk_request_threshold,
            "parallel": args.parallel if args.no_lockstep else None,
            "merge_strategy": args.merge_strategy,
            "lockstep_mode": None if args.no_lockstep else args.lockstep_mode}  # fmt: skip


def changed_settings(before: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """The :data:`OUTCOME_KEYS` whose values differ, in that order. A key missing from ``before`` differs, but
    for one of :data:`LATER_KEYS`, which an older file ran with at its default."""
    missing = object()

    def earlier(key: str) -> Any:
        if key in before:
            return before[key]
        return LATER_KEYS[key](before) if key in LATER_KEYS else missing

    return [key for key in OUTCOME_KEYS if earlier(key) != now[key]]


class SettingsMismatch(Exception):
    """A resumed ``--out``'s ``eval.json`` is unreadable, or its settings are not this command's."""


def earlier_commands(path: Path, settings: dict[str, Any]) -> list[str]:
    """The commands that wrote into a resumed ``--out`` before, from its ``eval.json`` at ``path``. Raises
    :class:`SettingsMismatch` (the message says what differs) when the file is unreadable or its settings differ
    from ``settings``."""
    try:
        kept = json.loads(path.read_text())
        if not isinstance(kept, dict) or not isinstance(kept.get("settings"), dict):
            raise ValueError("not a JSON object with a settings object")
        commands = kept.get("commands", [])
        if not isinstance(commands, list) or not all(isinstance(c, str) for c in commands):
            raise ValueError("its commands are not a list of strings")
    except (OSError, ValueError) as exc:
        raise SettingsMismatch(f"{path} is unreadable ({exc}): the settings the finished trials ran with are "
                               "unknown; restore it, or another --out") from exc  # fmt: skip
    if changed := changed_settings(kept["settings"], settings):
        was = ", ".join(f"{k}={kept['settings'].get(k)!r} (now {settings[k]!r})" for k in changed)
        raise SettingsMismatch(f"--resume with other settings than {path} would mix two runs in one report: "
                               f"{was}. Use those, or another --out")  # fmt: skip
    return commands


def write_settings(path: Path, settings: dict[str, Any], commands: list[str]) -> None:
    """``eval.json`` replaced whole (a temporary file renamed over it), so a crash never leaves half of it."""
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps({"settings": settings, "commands": commands}, indent=2))
    os.replace(partial, path)


def _size(text: str) -> tuple[int, int]:
    width, sep, height = text.lower().partition("x")
    if not sep or not width.isdigit() or not height.isdigit() or not (16 <= int(width) <= 4096):
        raise argparse.ArgumentTypeError(f"a camera size is WIDTHxHEIGHT, e.g. 256x256, got {text!r}")
    return int(width), int(height)


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"a fraction in [0, 1], got {text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vlacell eval", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--suite", default="smoke", help="paper, smoke, or a suite file (YAML)")
    policy = parser.add_mutually_exclusive_group()
    policy.add_argument("--policy", choices=("scripted", "random"), default="scripted",
                        help="the scripted expert (privileged), or uniform random actions")  # fmt: skip
    policy.add_argument("--policy-path", type=Path, help="a LeRobot checkpoint directory")
    parser.add_argument("--resize-images", action="store_true",
                        help="with --policy-path: resize the cameras' images to the checkpoint's size (area "
                             "interpolation, as vlacell export --image-size does)")  # fmt: skip
    parser.add_argument("--trials-per-case", type=int, default=1, help="repeat every trial this often")
    parser.add_argument("--seed", type=int, default=0, help="the random policy's seed")
    parser.add_argument("--out", type=Path, default=Path("vlacell-eval"))
    parser.add_argument("--resume", action="store_true", help="keep the trials in --out and run the rest")
    parser.add_argument("--parallel", type=int, default=1, help="cells side by side (one per 2 cores or so)")
    parser.add_argument("--only", default="", help="comma-separated test ids (T1,T3)")
    parser.add_argument(
        "--time-limit-s", type=float, help="per trial, in the cell's time (default: the suite's)"
    )
    parser.add_argument(
        "--camera-size", type=_size, help="the twin's cameras, WIDTHxHEIGHT (default 256x256)"
    )
    parser.add_argument("--lockstep-budget-ms", type=float, default=0.0,
                        help="simulated time a chunk request may take before the twin holds its time")  # fmt: skip
    parser.add_argument("--no-lockstep", action="store_true", help="pace the twin to wall time instead")
    parser.add_argument("--lockstep-mode", choices=LOCKSTEP_MODES, default="exact",
                        help="exact (default): every chunk request holds the twin's time until its answer, which "
                             "is queued --lockstep-budget-ms later, so a scene gives one trajectory on any host; "
                             "overlap: the policy computes while the twin runs on, holding only when the queue "
                             "runs dry (faster, but an outcome then depends on the host's timing)")  # fmt: skip
    parser.add_argument("--chunk-request-threshold", type=_fraction, metavar="F",
                        help="the robot asks for the next chunk when this fraction of the last one is left "
                             "(default 0.5; higher: re-plans more often, more inferences)")  # fmt: skip
    parser.add_argument("--merge-strategy", choices=[m.value for m in MergeStrategy],
                        help="how the robot combines overlapping chunks (default weighted_average; "
                             "temporal_ensemble: ACT's mean over every chunk that predicted a step)")  # fmt: skip
    parser.add_argument("--ready-timeout-s", type=float, default=180.0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """See the module docstring."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.trials_per_case < 1 or args.parallel < 1:
        say("vlacell eval: --trials-per-case and --parallel must be at least 1", err=True)
        return 2
    try:
        suite = load_suite(args.suite)
    except SuiteError as exc:
        say(f"vlacell eval: {exc}", err=True)
        return 2
    only = tuple(t for t in args.only.split(",") if t)
    unknown = [t for t in only if t not in {s.id for s in suite.spec.tests}]
    if unknown:
        say(f"vlacell eval: --only names tests the suite does not have: {', '.join(unknown)}", err=True)
        return 2
    out: Path = args.out.resolve()
    results = out / "trials.jsonl"
    if results.exists() and not args.resume:
        say(f"vlacell eval: {results} exists: --resume to go on, or another --out", err=True)
        return 2
    settings_path, settings = out / SETTINGS_FILE, outcome_settings(args, suite)
    command = "vlacell eval " + shlex.join(list(sys.argv[1:] if argv is None else argv))
    before: list[str] = []
    if args.resume and settings_path.exists():
        try:
            before = earlier_commands(settings_path, settings)
        except SettingsMismatch as exc:
            say(f"vlacell eval: {exc}", err=True)
            return 2
    elif args.resume and results.exists():
        say(f"warning: {settings_path} is missing (a directory from before eval recorded its settings): the "
            "finished trials' settings cannot be checked; going on with these", err=True)  # fmt: skip
    options = EvalOptions(suite=suite, out=out, policy=args.policy, policy_path=args.policy_path,
                          trials_per_case=args.trials_per_case, seed=args.seed, parallel=args.parallel,
                          resume=args.resume, time_limit_s=args.time_limit_s, camera_size=args.camera_size,
                          lockstep=not args.no_lockstep, lockstep_budget_ms=args.lockstep_budget_ms,
                          ready_timeout_s=args.ready_timeout_s, only=only,
                          resize_images=args.resize_images,
                          chunk_request_threshold=args.chunk_request_threshold,
                          merge_strategy=args.merge_strategy,
                          lockstep_exact=args.lockstep_mode == "exact")  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    done = read_done(results)
    jobs = [job for job in options.jobs() if job.key not in done]
    # a resume that runs nothing (a learning curve passing a finished point) leaves the list as it was
    commands = [*before, command] if jobs or not before else before
    write_settings(settings_path, settings, commands)
    say(f"suite {suite.spec.name}: {len(options.jobs())} trial(s), {len(done)} done before, {len(jobs)} to run; "
        f"results in {out}")  # fmt: skip
    started = time.monotonic()
    status, rtfs = 0, []
    with results.open("a") as sink:

        def keep(row: dict[str, Any]) -> None:
            sink.write(json.dumps(row) + "\n")
            sink.flush()

        stop_like_ctrl_c()  # SIGTERM / SIGHUP: the current trials stop, the finished ones are kept
        try:
            if jobs:
                rtfs = asyncio.run(run_jobs(options, jobs, keep, lambda line: say(line, err=True)))
        except KeyboardInterrupt:
            say("interrupted: the finished trials are kept (--resume goes on)", err=True)
            status = 130
        except EvalError as exc:
            say(f"vlacell eval: {exc}", err=True)
            status = 1
    rows = list(read_done(results).values())
    order = {job.key: i for i, job in enumerate(options.jobs())}
    rows.sort(key=lambda r: order.get(r["key"], len(order)))
    # cell seconds per host second of each trial (resets and episode start / stop included)
    factors = [r["duration_s"] / r["wall_s"] for r in rows if r.get("wall_s") and r.get("duration_s")]
    meta = {"policy": str(args.policy_path) if args.policy_path else args.policy, "seed": args.seed,
            "command": command, "commands": commands,
            "trials_run": len(rows), "wall_s": round(sum(float(r.get("wall_s") or 0) for r in rows), 1),
            "this_run_wall_s": round(time.monotonic() - started, 1),
            "rtf_median": round(statistics.median(factors), 2) if factors else None,
            "rtf_clock_median": round(statistics.median(rtfs), 2) if rtfs else None,
            "camera_size": args.camera_size, "lockstep": not args.no_lockstep,
            "lockstep_mode": settings["lockstep_mode"], "lockstep_budget_ms": args.lockstep_budget_ms,
            "merge_strategy": args.merge_strategy}  # fmt: skip
    report = build(suite, rows, meta)
    paths = write_report(out, report)
    place = place_rate(rows)
    say(f"place {place.k}/{place.n} ({place.percent or 0:.1f} %); report: {', '.join(str(p) for p in paths)}")
    if status == 0 and (report["errors"] or len(rows) < len(options.jobs())):
        status = 1
    return status
