"""The evaluation report: ``report.json``, ``report.md`` and ``chart.png``, laid out like the reference's tables.

Per test and per variant: n, pick %, place %, PASP % (and, where the test measures them, which cube was taken,
colour compliance, "found the box"), each rate with its 95 % Wilson interval, the reference's figure beside it;
the aggregates as the paper makes them (ID = T1, T3, T4; OOD = T2, T5, T8, T9; all = both); per-trial rows with
their MCAP file. Trials that could not run (an ``error``) are listed and left out of every rate. Pure functions
of the suite and the result rows, apart from :func:`write_report` (files) and :func:`chart` (matplotlib).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vlacell.tools.evaluation.plan import Suite
from vlacell.tools.evaluation.scoring import NEAR_M, Rate, TrialScore, approach_summary, rates

#: the reference's aggregates: which groups of tests, in the paper's order
GROUPS: dict[str, tuple[str, ...]] = {"ID": ("ID",), "OOD": ("OOD",), "all": ("ID", "OOD")}


def score_of(row: dict[str, Any]) -> TrialScore:
    """The score of a result row (``trials.jsonl``); rows written before a field existed read as unmeasured."""
    return TrialScore(
        picked=bool(row.get("picked")),
        placed=bool(row.get("placed")),
        taken=row.get("taken"),
        correct=row.get("correct"),
        correct_place=row.get("correct_place"),
        found_box=row.get("found_box"),
        duration_s=float(row.get("duration_s") or 0.0),
        approach_m=row.get("approach_m"),
        closed_at_m=row.get("closed_at_m"),
        closed_above_m=row.get("closed_above_m"),
    )


def build(suite: Suite, rows: Sequence[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    """The report as data (what ``report.json`` holds)."""
    scored = [r for r in rows if not r.get("error")]
    by_variant: dict[tuple[str, str], list[TrialScore]] = {}
    for row in scored:
        by_variant.setdefault((row["test"], row["variant"]), []).append(score_of(row))
    tests = []
    for test in suite.spec.tests:
        variants = []
        all_scores: list[TrialScore] = []
        colors = sorted({c for v in test.variants for c in v.cubes}) if test.score.value == "choice" else []
        for variant in test.variants:
            scores = by_variant.get((test.id, variant.name), [])
            all_scores += scores
            variants.append({"name": variant.name, "box": variant.box.label() if variant.box else "",
                             "reference": variant.reference, **rates(scores, colors).as_dict(),
                             "approach": approach_summary(scores)})  # fmt: skip
        tests.append({"id": test.id, "title": test.title, "group": test.group, "score": test.score.value,
                      "variants": variants, "total": {**rates(all_scores, colors).as_dict(),
                                                      "approach": approach_summary(all_scores)}})  # fmt: skip
    aggregates = {}
    for name, groups in GROUPS.items():
        group_tests = {t.id for t in suite.spec.tests if t.group in groups}
        scores = [score_of(r) for r in scored if r["test"] in group_tests]
        aggregates[name] = {"tests": sorted(group_tests), **rates(scores).as_dict(),
                            "reference": suite.spec.reference.aggregates.get(name, {})}  # fmt: skip
    errors = [{"key": r["key"], "error": r["error"]} for r in rows if r.get("error")]
    return {"suite": suite.spec.name, "title": suite.spec.title, "source": suite.source, "meta": meta,
            "tests": tests, "aggregates": aggregates, "reference_source": suite.spec.reference.source,
            "errors": errors, "trials": list(rows)}  # fmt: skip


def _pct(rate: dict[str, Any]) -> str:
    if not rate or rate.get("percent") is None:
        return "-"
    low, high = rate["ci95"]
    return f"{rate['percent']:.1f} [{low:.0f}-{high:.0f}]"


def _ref(reference: dict[str, float], name: str) -> str:
    return f"{reference[name]:g}" if name in reference else "-"


#: the per-test column of the closest approach
_APPROACH = "closest approach cm, median [min-max]"


def _cm(metres: float | None) -> str:
    return "-" if metres is None else f"{100 * metres:.1f}"


def _approach_cells(summary: dict[str, Any]) -> list[str]:
    """The closest approach and the closed-near rate of an :func:`approach_summary`, as table cells."""
    cm = summary.get("approach_cm")  # None when no trial measured it
    if not cm:
        return ["-", "-"]
    return [f"{cm['median']:.1f} [{cm['min']:.1f}-{cm['max']:.1f}]", _pct(summary["closed_near"])]


def _commands(meta: dict[str, Any]) -> str:
    """The report's command line, or its command lines in order when ``--resume`` went on from another run."""
    commands = meta.get("commands") or [meta.get("command")]
    if len(commands) == 1:
        return f"- command: `{commands[0]}`"
    return (
        f"- commands, one after the other into this directory: {', then '.join(f'`{c}`' for c in commands)}"
    )


def _timing(meta: dict[str, Any]) -> str:
    """How the twin kept time with the policy, and how the robot merged chunks (reports from before these were
    recorded say nothing)."""
    if "lockstep_mode" not in meta:
        return ""
    if not meta.get("lockstep"):
        cell = "paced to wall time (the policy's real latency counts)"
    elif meta["lockstep_mode"] == "exact":
        cell = (f"exact lockstep (every chunk request holds the twin's time; its answer is queued "
                f"{meta.get('lockstep_budget_ms') or 0:g} ms of cell time later)")  # fmt: skip
    else:
        cell = (
            "overlapping lockstep (the policy computes while the twin runs on; outcomes depend on the host)"
        )
    merge = meta.get("merge_strategy") or "the robot's default (weighted_average)"
    return f"- the twin: {cell}; chunks merged: {merge}"


def markdown(report: dict[str, Any]) -> str:
    """``report.md``: the aggregates, then a table per test, then the trials."""
    meta = report["meta"]
    lines = [f"# vlacell eval: {report['suite']}", "", report["title"], "",
             f"- policy: {meta.get('policy')}; trials: {meta.get('trials_run')} run, {len(report['errors'])} "
             f"failed to run; host time in trials {meta.get('wall_s', 0) / 60:.1f} min; cell seconds per host "
             f"second (median per trial, resets included) {meta.get('rtf_median')}",
             _commands(meta), *([_timing(meta)] if _timing(meta) else []),
             f"- rates in % with their 95 % Wilson interval [low-high]; the reference's figures "
             f"({report['reference_source']}) beside ours", "",
             "## Aggregates (as the paper: ID = T1, T3, T4; OOD = T2, T5, T8, T9)", "",
             "| group | n | pick | place | PASP | reference pick / place / PASP |",
             "|---|---:|---|---|---|---|"]  # fmt: skip
    for name, agg in report["aggregates"].items():
        ref = agg.get("reference") or {}
        lines.append(f"| {name} | {agg['n']} | {_pct(agg['pick'])} | {_pct(agg['place'])} | {_pct(agg['pasp'])} | "
                     f"{_ref(ref, 'pick')} / {_ref(ref, 'place')} / {_ref(ref, 'pasp')} |")  # fmt: skip
    for test in report["tests"]:
        extra = sorted(
            {k for v in test["variants"] for k in v if k.startswith(("taken_", "correct", "found"))}
        )
        near = any((v.get("approach") or {}).get("measured") for v in test["variants"])
        columns = extra + ([_APPROACH, f"closed within {NEAR_M * 100:g} cm"] if near else [])
        lines += ["", f"## {test['id']}: {test['title']}", "",
                  "| variant | n | pick | place | PASP | " + " | ".join(columns) + (" | " if columns else "")
                  + "reference |", "|---|---:|---|---|---|" + "---|" * len(columns) + "---|"]  # fmt: skip
        for v in [*test["variants"], {"name": "**all**", **test["total"], "reference": {}}]:
            ref = ", ".join(f"{k} {val:g}" for k, val in v.get("reference", {}).items()) or "-"
            cells = [_pct(v.get(k, {})) for k in extra]
            if near:
                cells += _approach_cells(v.get("approach") or {})
            lines.append(f"| {v['name']} | {v['n']} | {_pct(v['pick'])} | {_pct(v['place'])} | {_pct(v['pasp'])} | "
                         + "".join(f"{c} | " for c in cells) + f"{ref} |")  # fmt: skip
    if report["errors"]:
        lines += ["", "## Trials that did not run", ""] + [
            f"- {e['key']}: {e['error']}" for e in report["errors"]
        ]
    lines += ["", "## Trials", "", "closest: the TCP's closest horizontal approach to the cube; closed at: the closest "
              "with the gripper closed, and the TCP's height above the cube's centre then (cm)", "",
              "| trial | pick | place | taken | closest cm | closed at cm (height) | cell s | host s | MCAP |",
              "|---|---|---|---|---:|---:|---:|---:|---|"]  # fmt: skip
    for row in report["trials"]:
        mark = {True: "yes", False: "no", None: "-"}
        closed = "-" if row.get("closed_at_m") is None else (
            f"{100 * row['closed_at_m']:.1f} ({100 * (row.get('closed_above_m') or 0.0):+.1f})")  # fmt: skip
        lines.append(f"| {row['key']} | {mark[row.get('picked')]} | {mark[row.get('placed')]} | "
                     f"{row.get('taken') or '-'} | {_cm(row.get('approach_m'))} | {closed} | "
                     f"{row.get('duration_s', 0):.1f} | {row.get('wall_s', 0):.1f} | "
                     f"{Path(row['mcap']).name if row.get('mcap') else '-'} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def chart(report: dict[str, Any], path: Path) -> None:
    """``chart.png``: pick and place per test with their 95 % intervals; the reference's place rate marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tests = report["tests"]
    names = [t["id"] for t in tests]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(names) + 2), 4.2), dpi=120)
    width = 0.38
    for offset, metric, color in ((-width / 2, "pick", "#4c72b0"), (width / 2, "place", "#55a868")):
        values, low, high = [], [], []
        for t in tests:
            rate = t["total"][metric]
            p = rate["percent"] if rate["percent"] is not None else math.nan
            ci = rate["ci95"] or [p, p]
            values.append(p)
            low.append(max(0.0, p - ci[0]) if not math.isnan(p) else 0.0)
            high.append(max(0.0, ci[1] - p) if not math.isnan(p) else 0.0)
        xs = [i + offset for i in range(len(names))]
        ax.bar(xs, values, width, label=f"{metric} (vlacell, twin)", color=color, yerr=[low, high], capsize=3)
    for i, t in enumerate(tests):
        refs = [v["reference"].get("place") for v in t["variants"] if v["reference"].get("place") is not None]
        if refs:
            ref = sum(refs) / len(refs)
            ax.plot([i - 0.45, i + 0.45], [ref, ref], color="#c44e52", linewidth=2,
                    label="reference place (real robot)" if i == 0 else None)  # fmt: skip
    ax.set_xticks(range(len(names)), names)
    ax.set_ylim(0, 105)
    ax.set_ylabel("% of trials (95 % Wilson interval)")
    ax.set_title(f"vlacell eval {report['suite']}: {report['meta'].get('policy')}")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(out: Path, report: dict[str, Any]) -> list[Path]:
    """Write ``report.json``, ``report.md`` and ``chart.png`` into ``out``; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "report.json", out / "report.md", out / "chart.png"]
    paths[0].write_text(json.dumps(report, indent=2, default=str) + "\n")
    paths[1].write_text(markdown(report))
    chart(report, paths[2])
    return paths


def place_rate(rows: Sequence[dict[str, Any]]) -> Rate:
    """Places among the trials that ran."""
    ran = [r for r in rows if not r.get("error")]
    return Rate(sum(bool(r.get("placed")) for r in ran), len(ran))
