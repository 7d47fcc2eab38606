"""``vlacell learning-curve``: a suite run on every checkpoint of a training run, place rate against steps.

    vlacell learning-curve --run runs/act --suite smoke --out curve-act
    vlacell learning-curve --run runs/act --suite paper --only T1 --out curve-act-t1 --trials-per-case 1

For each ``RUN/checkpoints/<step>/pretrained_model`` (``lerobot-train``'s layout; ``last`` is a link and is
skipped), ``vlacell eval`` runs into ``OUT/<step>/`` (resumable: finished trials are kept, a finished
checkpoint is not run again, and one evaluated with other settings stops the curve with eval's reason), then
``OUT/curve.json`` (per step: trials, pick and place with their 95 % Wilson intervals, and how near the policy
came: the median closest approach of the TCP to the cube and the trials whose gripper closed within 3 cm of it)
and ``OUT/curve.png`` (rates above, approach below) are written. Exit status:
0 when every checkpoint was evaluated, 1 when one could not be, 2 for bad arguments (eval's too: a point
evaluated with other settings), 130 when interrupted (``vlacell learning-curve`` again goes on).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vlacell.robot.executor import MergeStrategy
from vlacell.tools.cli import say
from vlacell.tools.evaluation import cli as eval_cli
from vlacell.tools.evaluation.report import score_of
from vlacell.tools.evaluation.runner import read_done
from vlacell.tools.evaluation.scoring import approach_summary, wilson


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """(step, policy directory) of every numbered checkpoint of a lerobot-train run, by step."""
    found = []
    for path in (run / "checkpoints").glob("*/pretrained_model"):
        if path.parent.name.isdigit() and (path / "model.safetensors").is_file():
            found.append((int(path.parent.name), path))
    return sorted(found)


def point(step: int, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One point of the curve: trials that ran, picks and places with their Wilson intervals (%), and the
    approach summary (:func:`~.scoring.approach_summary`) of the trials that ran."""
    ran = [r for r in rows if not r.get("error")]
    out: dict[str, Any] = {"step": step, "trials": len(ran), "errors": len(rows) - len(ran)}
    for what in ("picked", "placed"):
        k = sum(bool(r.get(what)) for r in ran)
        interval = wilson(k, len(ran))
        out[what] = {"k": k, "percent": 100.0 * k / len(ran) if ran else None,
                     "ci95": [100.0 * v for v in interval] if interval else None}  # fmt: skip
    out["approach"] = approach_summary([score_of(r) for r in ran])
    return out


def plot(points: Sequence[dict[str, Any]], title: str, path: Path) -> None:
    """Pick and place rate (%) against training steps, with 95 % intervals, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    near = [p for p in points if (p.get("approach") or {}).get("approach_cm")]
    if near:
        fig, (ax, below) = plt.subplots(2, 1, figsize=(7.0, 6.4), dpi=120, sharex=True,
                                        gridspec_kw={"height_ratios": [3, 2]})  # fmt: skip
    else:
        fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=120)
    steps = [p["step"] for p in points]
    for what, colour in (("placed", "tab:green"), ("picked", "tab:blue")):
        values = [p[what]["percent"] or 0.0 for p in points]
        # the interval's ends around the value (never negative: a Wilson end can round a hair past it)
        low = [max(0.0, v - (p[what]["ci95"] or [v, v])[0]) for v, p in zip(values, points, strict=True)]
        high = [max(0.0, (p[what]["ci95"] or [v, v])[1] - v) for v, p in zip(values, points, strict=True)]
        ax.errorbar(steps, values, yerr=[low, high], marker="o", capsize=3, color=colour,
                    label="place" if what == "placed" else "pick")  # fmt: skip
    ax.set_ylabel("% of trials")
    ax.set_ylim(-5, 105)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    if near:
        at = [p["step"] for p in near]
        cm = [p["approach"]["approach_cm"] for p in near]
        median = [c["median"] for c in cm]
        spread = [[m - c["min"] for m, c in zip(median, cm, strict=True)],
                  [c["max"] - m for m, c in zip(median, cm, strict=True)]]  # fmt: skip
        below.errorbar(at, median, yerr=spread, marker="o", capsize=3, color="tab:purple",
                       label="closest approach, median [min-max]")  # fmt: skip
        closed = [p["approach"]["closed_near"]["percent"] or 0.0 for p in near]
        twin = below.twinx()
        twin.plot(at, closed, marker="s", linestyle="--", color="tab:orange", label="closed within 3 cm (%)")
        twin.set_ylim(-5, 105)
        twin.set_ylabel("% closed within 3 cm")
        below.set_ylabel("TCP to cube, cm")
        below.set_ylim(bottom=0)
        below.grid(alpha=0.3)
        below.legend(loc="upper left", fontsize=8)
        twin.legend(loc="upper right", fontsize=8)
        below.set_xlabel("training steps")
    else:
        ax.set_xlabel("training steps")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vlacell learning-curve", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--run", type=Path, required=True, help="a lerobot-train output directory")
    parser.add_argument("--suite", default="smoke")
    parser.add_argument("--only", default="", help="comma-separated test ids")
    parser.add_argument("--trials-per-case", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--camera-size", help="the twin's cameras, WIDTHxHEIGHT (default: the suite's runs)")
    parser.add_argument("--time-limit-s", type=float)
    parser.add_argument("--every", type=int, default=1, help="evaluate every n-th checkpoint (and the last)")
    parser.add_argument("--resize-images", action="store_true", help="as vlacell eval --resize-images")
    parser.add_argument("--chunk-request-threshold", type=eval_cli._fraction,
                        help="as vlacell eval --chunk-request-threshold")  # fmt: skip
    parser.add_argument("--merge-strategy", choices=[m.value for m in MergeStrategy],
                        help="as vlacell eval --merge-strategy")  # fmt: skip
    parser.add_argument("--lockstep-mode", choices=eval_cli.LOCKSTEP_MODES,
                        help="as vlacell eval --lockstep-mode (default exact)")  # fmt: skip
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """See the module docstring."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    found = checkpoints(args.run)
    if not found:
        say(f"vlacell learning-curve: no checkpoints under {args.run / 'checkpoints'}", err=True)
        return 2
    chosen = [c for i, c in enumerate(found) if i % max(1, args.every) == 0 or i == len(found) - 1]
    status = 0
    points = []
    for step, policy in chosen:
        out = args.out / f"{step:06d}"
        eval_argv = ["--suite", args.suite, "--policy-path", str(policy), "--out", str(out),
                     "--trials-per-case", str(args.trials_per_case)]  # fmt: skip
        for flag, value in (("--only", args.only), ("--camera-size", args.camera_size),
                            ("--time-limit-s", args.time_limit_s),
                            ("--chunk-request-threshold", args.chunk_request_threshold),
                            ("--merge-strategy", args.merge_strategy),
                            ("--lockstep-mode", args.lockstep_mode)):  # fmt: skip
            if value is not None and value != "":
                eval_argv += [flag, str(value)]
        if args.resize_images:
            eval_argv.append("--resize-images")
        if (out / "trials.jsonl").exists():
            # a finished point runs nothing again, but eval refuses it when its settings were other ones
            eval_argv.append("--resume")
        say(f"checkpoint {step}: vlacell eval {' '.join(eval_argv)}")
        code = eval_cli.main(eval_argv)
        if code in (2, 130):  # bad arguments (eval said why), or interrupted
            return code
        status = status or (1 if code else 0)
        points.append(point(step, list(read_done(out / "trials.jsonl").values())))
        last = points[-1]
        cm = last["approach"]["approach_cm"]
        closest = f", closest approach median {cm['median']:.1f} cm" if cm else ""
        say(
            f"checkpoint {step}: place {last['placed']['k']}/{last['trials']}, pick {last['picked']['k']}{closest}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "curve.json").write_text(json.dumps({"run": str(args.run), "suite": args.suite,
                                                     "only": args.only, "points": points}, indent=2))  # fmt: skip
    title = (
        f"{args.run.name}: {args.suite} suite{' ' + args.only if args.only else ''}, place / pick vs steps"
    )
    plot(points, title, args.out / "curve.png")
    say(f"curve: {args.out / 'curve.json'}, {args.out / 'curve.png'}")
    return status
