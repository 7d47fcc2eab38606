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
from collections.abc import Callable
from pathlib import Path
from typing import Any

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
from vlacell.mcap.reader import EpisodeFile
from vlacell.tools.cli import say
from vlacell.tools.replay import ReplaySettings, declare_publishers, retarget

#: what a live cell's robot, policy and recorder would publish themselves: not replayed in evaluation
_SKIPPED = ("episode.events", "robot.chunk_request", "policy.actions", "policy.observations", "robot.twist",
            "robot.pose", "robot.joint", "robot.gripper")  # fmt: skip


def recorded_cell(episode: EpisodeFile) -> str:
    """The cell the recording was made in (metadata, else the first key)."""
    cell = episode.metadata.get("vlacell.episode", {}).get("cell")
    if cell:
        return cell
    for key in episode.topics():
        return key.split("/")[1]
    raise ValueError("the recording has no messages")


def action_timeline(
    episode: EpisodeFile, cell: str, mapping: ActionMapping
) -> tuple[list[int], np.ndarray[Any, Any]]:
    """Stamps (ns, increasing) and the labelled action (float32 (N, 7)) of every recorded robot state."""
    stamps: list[int] = []
    actions: list[np.ndarray[Any, Any]] = []
    closed = False
    for record in episode.iter_messages(keys=[TOPICS["robot.state"].key(cell)]):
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
        raise ValueError("the recording has no robot.state messages to compare with")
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


async def run_evaluation(episode: EpisodeFile, settings: ReplaySettings, args: argparse.Namespace) -> int:
    """See the module docstring. Returns 0 when at least one chunk was compared, else 1."""
    source_cell = recorded_cell(episode)
    mapping = ActionMapping(linear_scale_mps=args.linear_scale_mps or 0.05,
                            angular_scale_radps=args.angular_scale_radps)  # fmt: skip
    stamps, actions = action_timeline(episode, source_cell, mapping)
    task = episode.metadata.get("vlacell.episode", {}).get("task", "")
    skipped = {TOPICS[name].key(settings.cell) for name in _SKIPPED if not TOPICS[name].placeholders}
    frames_key = TOPICS["camera.frames"].key(settings.cell)
    bus = Bus(settings.bus, cell=settings.cell, service="evaluator")
    await bus.open()
    queries: list[dict[str, Any]] = []
    timeouts = 0
    try:
        await bus.wait_for_service("policy", timeout_s=30)
        chunks = bus.subscribe(POLICY_ACTIONS, depth=64)
        events, request = bus.publisher(EPISODE_EVENTS), bus.publisher(ROBOT_CHUNK_REQUEST)
        publishers = declare_publishers(episode, bus, lambda key: key not in skipped)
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
        for record in episode.iter_messages():
            key = retarget(record.key, settings.cell)
            if key in skipped:
                continue
            frames = record.message
            pending.discard(key)
            query = (key == frames_key and isinstance(frames, FrameSet) and frames.complete and not pending
                     and frames.header.stamp_ns >= next_query)  # fmt: skip
            if query:
                while chunks.get_nowait() is not None:  # chunks of earlier observations
                    pass
            publishers[key].put(record.wire_payload(), record.encoding)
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
    finally:
        await bus.close()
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
    return 0 if queries else 1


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
