"""``vlacell collect``: demonstrations with the scripted expert through the real cell, one MCAP file per episode.

    vlacell collect --episodes 200 --out demos                 # the reference distribution, seed 0
    vlacell collect --episodes 200 --out demos --resume        # after Ctrl-C or a crash: the episodes left
    vlacell export demos/recordings/*.mcap --to datasets/demos --preset twin

The plan (:mod:`.distribution`) is drawn first and written to ``OUT/plan.yaml`` (an evaluation suite: ``vlacell
eval --suite OUT/plan.yaml`` would run the same scenes), with the arguments in ``OUT/collect.json``; ``--resume``
refuses arguments that would draw a different plan. Every episode runs through the same cells as ``vlacell
eval`` (robot on the twin in exact lockstep, as fast as the cores allow, so a plan gives the same episodes on
any host; camera; the scripted expert; the recorder)
and is stopped as ``success`` when the cube ended in the box, else ``failure``: failed episodes are kept, marked
in their metadata and in ``OUT/trials.jsonl`` (``vlacell export`` leaves them out unless asked). A progress line
with the ETA is printed per episode.

Exit status: 0 when every episode ran, 1 when some could not run (or a cell did not start), 2 for bad
arguments, 130 when interrupted (``--resume`` goes on).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from vlacell.tools.cli import say
from vlacell.tools.collection.distribution import DistributionError, draw_plan, load_distribution
from vlacell.tools.evaluation.cli import _size
from vlacell.tools.evaluation.plan import SuiteError, SuiteSpec, expand
from vlacell.tools.evaluation.runner import EvalError, EvalOptions, read_done, run_jobs
from vlacell.tools.stopping import stop_like_ctrl_c

#: the arguments that decide the plan: --resume refuses to go on with others
PLAN_KEYS = ("episodes", "distribution", "seed")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vlacell collect", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--episodes", type=int, required=True, help="how many demonstrations")
    parser.add_argument(
        "--distribution", default="reference", help="reference, varied, or a distribution file (YAML)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the plan (scenes, starts, slips)")
    parser.add_argument("--out", type=Path, default=Path("vlacell-demos"))
    parser.add_argument(
        "--resume", action="store_true", help="keep the episodes in --out and record the rest"
    )
    parser.add_argument("--parallel", type=int, default=1, help="cells side by side (one per 2 cores or so)")
    parser.add_argument(
        "--camera-size", type=_size, help="the twin's cameras, WIDTHxHEIGHT (default 256x256)"
    )
    parser.add_argument("--ready-timeout-s", type=float, default=180.0)
    return parser


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts per kind (the row's test) and in all: episodes, placed, errors."""
    kinds: dict[str, dict[str, int]] = {}
    for row in rows:
        entry = kinds.setdefault(row["test"], {"episodes": 0, "placed": 0, "errors": 0})
        entry["episodes"] += 1
        entry["placed"] += int(bool(row.get("placed")))
        entry["errors"] += int(bool(row.get("error")))
    total = {k: sum(e[k] for e in kinds.values()) for k in ("episodes", "placed", "errors")}
    return {"kinds": kinds, "total": total}


def main(argv: Sequence[str] | None = None) -> int:
    """See the module docstring."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.episodes < 1 or args.parallel < 1:
        say("vlacell collect: --episodes and --parallel must be at least 1", err=True)
        return 2
    out: Path = args.out.resolve()
    manifest_path, results = out / "collect.json", out / "trials.jsonl"
    wanted = {"episodes": args.episodes, "distribution": args.distribution, "seed": args.seed}
    if results.exists() and not args.resume:
        say(f"vlacell collect: {results} exists: --resume to go on, or another --out", err=True)
        return 2
    if args.resume and manifest_path.exists():
        before = json.loads(manifest_path.read_text())
        if changed := [k for k in PLAN_KEYS if before.get(k) != wanted[k]]:
            was = ", ".join(f"{k}={before.get(k)!r}" for k in changed)
            say(f"vlacell collect: --resume with other {', '.join(changed)} than {manifest_path} ({was}) "
                "would draw another plan", err=True)  # fmt: skip
            return 2
    try:
        dist = load_distribution(args.distribution)
        spec_dict = draw_plan(dist, args.episodes, args.seed)
        suite = expand(SuiteSpec.model_validate(spec_dict), source=f"collect {dist.name} seed {args.seed}")
    except (DistributionError, SuiteError) as exc:
        say(f"vlacell collect: {exc}", err=True)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "plan.yaml").write_text(yaml.safe_dump(spec_dict, sort_keys=False))
    manifest = wanted | {"camera_size": args.camera_size, "distribution_spec": dist.model_dump(mode="json")}
    manifest_path.write_text(json.dumps(manifest, indent=2))
    options = EvalOptions(suite=suite, out=out, parallel=args.parallel, resume=args.resume,
                          camera_size=args.camera_size, ready_timeout_s=args.ready_timeout_s,
                          purpose="collect")  # fmt: skip
    done = read_done(results)
    jobs = [job for job in options.jobs() if job.key not in done]
    say(f"collect {dist.name}: {len(options.jobs())} episode(s), {len(done)} recorded before, {len(jobs)} to go;"
        f" recordings in {out / 'recordings'}")  # fmt: skip
    started = time.monotonic()
    status = 0
    with results.open("a") as sink:

        def keep(row: dict[str, Any]) -> None:
            sink.write(json.dumps(row) + "\n")
            sink.flush()

        stop_like_ctrl_c()
        try:
            if jobs:
                asyncio.run(run_jobs(options, jobs, keep, lambda line: say(line, err=True)))
        except KeyboardInterrupt:
            say("interrupted: the recorded episodes are kept (--resume goes on)", err=True)
            status = 130
        except EvalError as exc:
            say(f"vlacell collect: {exc}", err=True)
            status = 1
    rows = list(read_done(results).values())
    counts = summary(rows)
    (out / "summary.json").write_text(json.dumps(counts | {"this_run_wall_s": round(time.monotonic() - started, 1)},
                                                 indent=2))  # fmt: skip
    total = counts["total"]
    say(f"{total['episodes']} episode(s) recorded, {total['placed']} placed (kept for export), "
        f"{total['errors']} error(s); plan {out / 'plan.yaml'}")  # fmt: skip
    if status == 0 and (total["errors"] or len(rows) < len(options.jobs())):
        status = 1
    return status
