"""Exact vs overlapping lockstep: the host time a trial costs, and whether a run repeats itself.

Runs ``vlacell eval`` as a subprocess (the real command, every service a process) on one suite, with
``--lockstep-mode exact`` (the default: every chunk request holds the twin's time until its answer) and
``--lockstep-mode overlap`` (the baseline: the policy computes while the twin runs on) in turn, ``--rounds``
times, interleaved so machine drift hits both alike. Reads each run's ``trials.jsonl`` and reports per mode:
the median host seconds per trial and cell seconds per host second, and how many trials gave the very same row
(pick, place, cell time, closest approach, where the gripper closed) in every round.

Run from the repository root on an idle machine::

    .venv/bin/python benchmarks/lockstep.py                                   # the scripted expert, smoke T1-T9
    .venv/bin/python benchmarks/lockstep.py --suite docs/eval/t1-sample.yaml --rounds 2 \\
        --policy-path runs/learn/act/checkpoints/007000/pretrained_model -- --resize-images \\
        --time-limit-s 30 --chunk-request-threshold 0.9
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

MODES = ("exact", "overlap")
#: what a trial's row must repeat to count as the same trajectory
FIGURES = ("picked", "placed", "duration_s", "approach_m", "closed_at_m", "closed_above_m")


def run_eval(out: Path, mode: str, suite: str, policy: list[str], extra: list[str]) -> dict[str, Any]:
    argv = [sys.executable, "-m", "vlacell.tools.cli", "eval", "--suite", suite, "--out", str(out),
            "--lockstep-mode", mode, *policy, *extra]  # fmt: skip
    started = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()] if (
        out / "trials.jsonl"
    ).exists() else []  # fmt: skip
    return {"code": proc.returncode, "wall_s": time.monotonic() - started, "rows": rows,
            "tail": proc.stderr[-1500:]}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--suite", default="smoke")
    parser.add_argument("--policy-path", help="a checkpoint (default: the scripted expert)")
    parser.add_argument("extra", nargs="*", help="after --: more vlacell eval arguments, the same for both")
    args = parser.parse_args()
    print(f"# {' '.join(shlex.quote(a) for a in sys.argv)}")
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    policy = ["--policy-path", args.policy_path] if args.policy_path else []
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory(prefix="vlacell-lockstep-bench-") as tmp:
        for r in range(args.rounds):
            for mode in MODES:
                result = run_eval(Path(tmp) / f"{mode}-{r}", mode, args.suite, policy, args.extra)
                if result["code"] != 0:
                    print(f"round {r} {mode}: exit {result['code']}\n{result['tail']}")
                    return 1
                runs[mode].append(result)
                host = statistics.median(row["wall_s"] for row in result["rows"])
                print(f"round {r} {mode:8s} {len(result['rows'])} trials, {result['wall_s']:.0f} s, "
                      f"median {host:.1f} host s per trial")  # fmt: skip
    print("\n| lockstep | trials x rounds | host s per trial, median | cell s per host s, median | "
          "place % per round | trials with the same row in every round |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    exact_host = None
    for mode in MODES:
        rows = [row for run in runs[mode] for row in run["rows"]]
        host = statistics.median(row["wall_s"] for row in rows)
        factor = statistics.median(row["duration_s"] / row["wall_s"] for row in rows)
        places = " / ".join(
            f"{100 * sum(r['placed'] for r in run['rows']) / len(run['rows']):.0f}" for run in runs[mode]
        )
        by_key: dict[str, set[tuple[Any, ...]]] = {}
        for row in rows:
            by_key.setdefault(row["key"], set()).add(tuple(row[f] for f in FIGURES))
        same = sum(len(v) == 1 for v in by_key.values())
        ratio = "" if exact_host is None else f" ({host / exact_host:.2f}x exact's)"
        exact_host = exact_host or host
        print(f"| {mode} | {len(by_key)} x {args.rounds} | {host:.1f}{ratio} | {factor:.2f} | {places} | "
              f"{same} of {len(by_key)} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
