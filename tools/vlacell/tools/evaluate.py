"""Policy evaluation on a recording: ``vlacell replay FILE --evaluate``.

The running policy service (same cell, no robot service in it) is fed the recorded observations and asked for a
chunk every ``--query-every-s`` of recorded time; each predicted step is compared with the action the robot
actually applied at that step's target time in the recording (the reference's normalised 7-vector, labelled as
the exporter does: :func:`vlacell.dataset.features.label_action`).

1. Pass one reads the recorded ``robot.state`` stream into a timeline of labelled actions.
2. An ``EpisodeEvent(started)`` with the recorded task starts the policy; pass two republishes the recording as
   fast as possible, except what a live robot or recorder would say (episode events, chunk requests, action
   chunks, commands); after each frame set due for a query it publishes a ``ChunkRequest`` and waits for the
   chunk computed from exactly that frame set (matched by observation stamp), so the evaluation is synchronous
   and repeatable. ``EpisodeEvent(stopped)`` at the end.
3. The report (JSON) has, per query, the predicted and recorded actions; per action dimension the mean absolute
   error, RMSE and max error; and the mean absolute error per step of the chunk (how error grows with horizon).
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from vlacell.contracts.messages import (
    ActionChunk,
    ChunkRequest,
    EpisodeEvent,
    EpisodeEventKind,
    FrameSet,
    RobotState,
)
from vlacell.contracts.reference import REFERENCE_ACTION_NAMES, ActionMapping
from vlacell.contracts.topics import EPISODE_EVENTS, POLICY_ACTIONS, ROBOT_CHUNK_REQUEST, TOPICS
from vlacell.core.bus import Bus
from vlacell.dataset.features import gripper_closed, label_action
from vlacell.mcap.reader import EpisodeFile, RecordingError
from vlacell.tools.cli import say
from vlacell.tools.replay import (
    InvalidPayload,
    PayloadCheck,
    ReplaySettings,
    declare_publishers,
    vlacell_routes,
)

#: what a live cell's robot, policy and recorder would publish themselves: not replayed in evaluation
_SKIPPED = ("episode.events", "robot.chunk_request", "policy.actions", "policy.observations", "robot.twist",
            "robot.pose", "robot.joint", "robot.gripper")  # fmt: skip


#: what the evaluation reads from a recording: the robot's states (the actions to compare with) and frame sets
NEEDED: Final = ("robot.state", "camera.frames")


class EvaluationError(Exception):
    """A recording cannot be evaluated (what it lacks is the message)."""


def source_topics(routes: Mapping[str, str], cell: str) -> dict[str, str]:
    """{topic name of :data:`NEEDED`: the recorded topic routed onto it in ``cell``} for those present."""
    inverse = {key: topic for topic, key in routes.items()}
    return {name: inverse[TOPICS[name].key(cell)] for name in NEEDED if TOPICS[name].key(cell) in inverse}


def check_evaluable(episode: EpisodeFile, routes: Mapping[str, str], cell: str) -> None:
    """Raise :class:`EvaluationError` naming what ``episode`` lacks for an evaluation: a topic of
    :data:`NEEDED` (or its messages), or a complete frame set."""
    found = source_topics(routes, cell)
    counts = episode.topics()
    missing = [
        f"{name} ({TOPICS[name].key(cell)})" for name in NEEDED if not counts.get(found.get(name, ""), 0)
    ]
    if missing:
        have = ", ".join(sorted(t for t, n in counts.items() if n)) or "none"
        raise EvaluationError(
            f"--evaluate needs messages on {' and '.join(missing)}; the file has: {have[:300]}"
        )


def action_timeline(
    episode: EpisodeFile, state_topic: str, mapping: ActionMapping
) -> tuple[list[int], np.ndarray[Any, Any]]:
    """Stamps (ns, increasing) and the labelled action (float32 (N, 7)) of every robot state recorded on
    ``state_topic``. Raises :class:`EvaluationError` if there is none,
    :class:`~vlacell.mcap.reader.RecordingError` for an unreadable file."""
    stamps: list[int] = []
    actions: list[np.ndarray[Any, Any]] = []
    closed = False
    for record in episode.iter_messages(keys=[state_topic]):
        state = record.message
        if not isinstance(state, RobotState):
            continue
        if state.applied_gripper_position_m is not None:
            closed = gripper_closed(state.applied_gripper_position_m, mapping)
        action, _ = label_action(state, closed, mapping)
        if stamps and state.header.stamp_ns <= stamps[-1]:
            continue
        stamps.append(state.header.stamp_ns)
        actions.append(action)
    if not stamps:
        raise EvaluationError(f"no robot state on {state_topic} to compare with")
    return stamps, np.stack(actions)


def compare(chunk: ActionChunk, stamps: list[int], actions: np.ndarray[Any, Any]) -> dict[str, Any] | None:
    """Predicted vs recorded for every step of ``chunk`` inside the recording (None when none is)."""
    predicted, recorded, steps = [], [], []
    for k, t in enumerate(chunk.target_stamps_ns.tolist()):
        i = bisect.bisect_right(stamps, t) - 1
        if i < 0 or t > stamps[-1]:
            continue
        predicted.append(chunk.actions[k])
        recorded.append(actions[i])
        steps.append(k)
    if not steps:
        return None
    return {"observation_stamp_ns": chunk.observation_stamp_ns, "steps": steps,
            "predicted": np.asarray(predicted).tolist(), "recorded": np.asarray(recorded).tolist()}  # fmt: skip


def summarise(queries: list[dict[str, Any]], names: tuple[str, ...]) -> dict[str, Any]:
    """Per-dimension MAE / RMSE / max and the MAE per chunk step over every compared step."""
    if not queries:
        return {"steps_compared": 0}
    pred = np.concatenate([np.asarray(q["predicted"]) for q in queries])
    rec = np.concatenate([np.asarray(q["recorded"]) for q in queries])
    step = np.concatenate([np.asarray(q["steps"]) for q in queries])
    err = pred - rec
    per_step = {int(k): float(np.abs(err[step == k]).mean()) for k in np.unique(step)}
    return {
        "steps_compared": len(err),
        "per_dimension": {
            name: {
                "mae": float(np.abs(err[:, i]).mean()),
                "rmse": float(np.sqrt((err[:, i] ** 2).mean())),
                "max": float(np.abs(err[:, i]).max()),
            }
            for i, name in enumerate(names)
        },
        "mae": float(np.abs(err).mean()),
        "mae_per_step": per_step,
    }


async def _wait(condition: Callable[[], bool], timeout_s: float, failure: str) -> None:
    """Poll ``condition`` (every 2 ms) until it holds. Raises ``TimeoutError(failure)`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(failure)
        await asyncio.sleep(0.002)


async def run_evaluation(
    episode: EpisodeFile,
    routes: Mapping[str, str] | None,
    settings: ReplaySettings,
    args: argparse.Namespace,
    problems: Sequence[str] = (),
) -> int:
    """See the module docstring. ``routes`` (default :func:`~vlacell.tools.replay.vlacell_routes`) says where
    each recorded topic goes; ``problems`` are what is wrong with the file (cut, damaged), reported at the end.
    Returns 0 when at least one chunk was compared and nothing went wrong, else 1 (an ``error:`` line says
    why)."""
    routes = dict(routes) if routes is not None else vlacell_routes(episode, settings.cell)
    problems = list(problems)
    mapping = ActionMapping(linear_scale_mps=args.linear_scale_mps or 0.05,
                            angular_scale_radps=args.angular_scale_radps)  # fmt: skip
    try:
        check_evaluable(episode, routes, settings.cell)
        stamps, actions = action_timeline(
            episode, source_topics(routes, settings.cell)["robot.state"], mapping
        )
    except (EvaluationError, RecordingError) as exc:
        say(f"error: {args.file}: {exc}", err=True)
        return 1
    task = episode.metadata.get("vlacell.episode", {}).get("task", "")
    skipped = {TOPICS[name].key(settings.cell) for name in _SKIPPED if not TOPICS[name].placeholders}
    frames_key = TOPICS["camera.frames"].key(settings.cell)
    bus = Bus(settings.bus, cell=settings.cell, service="evaluator")
    await bus.open()
    queries: list[dict[str, Any]] = []
    timeouts = refused = 0
    first_refusal = ""
    try:
        try:
            await bus.wait_for_service("policy", timeout_s=30)
        except TimeoutError:
            raise TimeoutError(f"no policy service in cell {settings.cell!r} within 30 s") from None
        chunks = bus.subscribe(POLICY_ACTIONS, depth=64)
        events, request = bus.publisher(EPISODE_EVENTS), bus.publisher(ROBOT_CHUNK_REQUEST)
        publishers = declare_publishers(routes, bus, lambda key: key not in skipped)
        await events.wait_matched(timeout_s=30)  # the policy's subscriptions reached this process
        await request.wait_matched(timeout_s=30)
        if frames_key in publishers:
            await _wait(
                lambda: publishers[frames_key].matching, 30, "the policy never subscribed to frame sets"
            )
        episode_id = f"eval-{int(time.time())}"
        events.put(EpisodeEvent(header=events.header(), episode_id=episode_id, kind=EpisodeEventKind.STARTED,
                                task=task))  # fmt: skip
        next_query = 0
        # no query before the policy has seen every input stream the recording has (state, twin scene)
        inputs = {TOPICS[name].key(settings.cell) for name in ("robot.state", "sim.scene")}
        pending = inputs & set(publishers)
        check = PayloadCheck(settings.cell)
        for record in episode.iter_messages(keys=list(routes)):
            key = routes[record.key]
            if key in skipped:
                continue
            try:
                payload, encoding = check(key, record)
            except InvalidPayload as exc:
                refused += 1
                first_refusal = first_refusal or f"{record.key} at {record.log_time_ns}: {exc}"
                continue
            frames = record.message
            pending.discard(key)
            query = (key == frames_key and isinstance(frames, FrameSet) and frames.complete and not pending
                     and frames.header.stamp_ns >= next_query)  # fmt: skip
            if query:
                while chunks.get_nowait() is not None:  # chunks of earlier observations
                    pass
            publishers[key].put(payload, encoding)
            if not query or not isinstance(frames, FrameSet):
                continue
            next_query = frames.header.stamp_ns + int(args.query_every_s * 1e9)
            wanted = min(f.header.stamp_ns for f in frames.frames)
            await asyncio.sleep(0.05)  # the policy's latest-wins subscriptions hold what was just sent
            request.put(ChunkRequest(header=request.header(), remaining_steps=0, remaining_s=0.0,
                                     last_chunk_stamp_ns=0))  # fmt: skip
            chunk = await _wait_chunk(chunks, wanted, args.timeout_s)
            if chunk is None:
                timeouts += 1
                continue
            row = compare(chunk, stamps, actions)
            if row is not None:
                queries.append(row)
        events.put(EpisodeEvent(header=events.header(), episode_id=episode_id, kind=EpisodeEventKind.STOPPED))
        await asyncio.sleep(0.2)
    except RecordingError as exc:
        problems.append(f"reading stopped early: {exc}")
    except TimeoutError as exc:  # no policy service, or it never subscribed
        say(f"error: {args.file}: {exc or 'the policy service did not answer'}", err=True)
        return 1
    finally:
        await bus.close()
    if refused:
        problems.append(f"{refused} payload(s) refused (first: {first_refusal})")
    summary = summarise(queries, REFERENCE_ACTION_NAMES)
    report_path: Path = args.report or args.file.with_suffix(".eval.json")
    report = {"file": str(args.file), "task": task, "queries": len(queries), "unanswered": timeouts,
              "action_names": list(REFERENCE_ACTION_NAMES), "mapping": mapping.model_dump(), "summary": summary,
              "per_query": queries}  # fmt: skip
    await asyncio.to_thread(report_path.write_text, json.dumps(report, indent=1))
    say(f"{len(queries)} chunks compared ({timeouts} unanswered: see the policy's /info for rejections), "
          f"{summary.get('steps_compared', 0)} steps; "
          f"report: {report_path}")  # fmt: skip
    for name, stats in summary.get("per_dimension", {}).items():
        say(f"  {name:<16} MAE {stats['mae']:.4f}  RMSE {stats['rmse']:.4f}  max {stats['max']:.4f}")
    if not queries:
        problems.append("no chunk could be compared")
    if problems:
        say(f"error: evaluation of {args.file}: " + "; ".join(problems), err=True)
        return 1
    return 0


async def _wait_chunk(chunks: Any, wanted_stamp_ns: int, timeout_s: float) -> ActionChunk | None:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            chunk: ActionChunk = (await asyncio.wait_for(chunks.get(), left)).message
        except TimeoutError:
            return None
        if chunk.observation_stamp_ns == wanted_stamp_ns:
            return chunk
    say(f"no chunk for observation {wanted_stamp_ns} within {timeout_s:.0f} s", err=True)
    return None
