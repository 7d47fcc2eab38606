"""``vlacell up`` end to end: all four services as processes on the embedded peer network, one episode over the
recorder's HTTP API with the scripted expert in the twin, the MCAP holding every topic, Ctrl-C within 5 s."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from tests.conftest import Processes
from vlacell.contracts.topics import TOPICS, topic
from vlacell.core.bus import Bus
from vlacell.core.settings import BusSettings
from vlacell.mcap.reader import open_episode

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]

TASK = "Pick up the green cube and put it in the blue box."


def wait_for_table(
    log: Path, proc: subprocess.Popen[bytes], timeout_s: float = 180
) -> dict[str, tuple[str, str]]:
    """Service -> (HTTP URL, bus endpoint), from ``vlacell up``'s ready table."""
    deadline = time.monotonic() + timeout_s
    pattern = re.compile(r"^\s+(\w+)\s+(http://\S+)\s+\(bus (\S+)\)", re.MULTILINE)
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace")
        if "is up:" in text:
            return {m[1]: (m[2], m[3]) for m in pattern.finditer(text)}
        if proc.poll() is not None:
            pytest.fail(f"vlacell up exited with {proc.returncode}:\n{text}")
        time.sleep(0.5)
    pytest.fail(f"the cell did not come up:\n{log.read_text(errors='replace')}")


async def test_up_runs_an_episode_records_every_topic_and_stops_on_ctrl_c(
    cell: str, tmp_path: Path, processes: Processes
) -> None:
    proc, log = processes.start("-m", "vlacell.tools.cli", "up", "--cell", cell, "--free-ports", "--recordings-dir",
                                str(tmp_path / "rec"), "--log-dir", str(tmp_path / "logs"), name="up")  # fmt: skip
    try:
        services = await asyncio.to_thread(wait_for_table, log, proc)
        assert set(services) == {"robot", "camera", "policy", "recorder", "console"}
        bus = Bus(BusSettings(connect=tuple(bus for _, bus in services.values()), multicast_scouting=False),
                  cell=cell, service="tester")  # fmt: skip
        await bus.open()
        try:
            status = bus.subscribe(topic("sim.task"))
            await asyncio.sleep(1.0)
            recorder = services["recorder"][0]
            async with httpx.AsyncClient(base_url=recorder, timeout=30) as client:
                episode = (await client.post("/episodes", json={"task": TASK})).json()
                start, placed = time.monotonic(), False
                while time.monotonic() - start < 90 and not placed:
                    placed = bool((await asyncio.wait_for(status.get(), 10)).message.in_box.get("green"))
                assert placed, "the cube never reached the box"
                done = (
                    await client.post(f"/episodes/{episode['id']}/stop", json={"outcome": "success"})
                ).json()
        finally:
            await bus.close()
        expected = {TOPICS[name].key(cell) for name in ("robot.state", "robot.chunk_request", "camera.frames",
                                                       "policy.actions", "policy.observations", "sim.scene",
                                                       "sim.task", "episode.events")}  # fmt: skip
        expected |= {TOPICS["camera.device"].key(cell, camera=c) for c in ("top", "side", "wrist")}
        assert expected <= set(done["messages"]), sorted(expected - set(done["messages"]))
        assert done["status"] == "finished" and done["dropped"] == 0
        recording = open_episode(tmp_path / "rec" / done["file"])
        assert not recording.truncated and set(recording.topics()) >= expected
        assert recording.metadata["vlacell.episode"]["task"] == TASK
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        began = time.monotonic()
        code = await asyncio.to_thread(proc.wait, 30)
        stopped_s = time.monotonic() - began
    output = log.read_text()
    assert code == 0, output
    assert stopped_s < 5.0, f"stopping took {stopped_s:.1f} s"
    assert re.search(r"^stopped$", output, re.MULTILINE), output  # every service exited 0, none was killed


def test_the_robot_gets_the_checkpoint_s_action_mapping_and_the_policy_is_checked_against_it(
    tmp_path: Path,
) -> None:
    from vlacell.contracts.conventions import Conventions, write_conventions
    from vlacell.contracts.reference import TWIN_ACTION_MAPPING, ActionMapping
    from vlacell.tools.launch import CellPlan, policy_action_mapping, service_args

    assert policy_action_mapping(None)[0] == TWIN_ACTION_MAPPING  # the scripted expert's scale
    bare = tmp_path / "bare"
    bare.mkdir()
    mapping, source = policy_action_mapping(bare)
    assert mapping == ActionMapping() and "no vlacell_conventions.json" in source  # the reference's 0.05 m/s
    stamped = tmp_path / "stamped"
    stamped.mkdir()
    own = ActionMapping(linear_scale_mps=0.2, frame="base_link")
    write_conventions(stamped, Conventions(action_mapping=own))
    assert policy_action_mapping(stamped) == (own, str(stamped / "vlacell_conventions.json"))
    via_dataset = tmp_path / "ckpt"  # no file of its own: found through train_config.json -> the dataset
    via_dataset.mkdir()
    (tmp_path / "ds" / "meta").mkdir(parents=True)
    write_conventions(tmp_path / "ds" / "meta", Conventions(action_mapping=own))
    (via_dataset / "train_config.json").write_text(json.dumps({"dataset": {"root": str(tmp_path / "ds")}}))
    assert policy_action_mapping(via_dataset)[0] == own

    plan = CellPlan(action_mapping=own)
    robot = service_args("robot", plan)
    assert ActionMapping.model_validate_json(robot[robot.index("--action-mapping") + 1]) == own
    policy = service_args("policy", plan)
    assert ActionMapping.model_validate_json(policy[policy.index("--robot-action-mapping") + 1]) == own


def test_the_reference_twin_cameras_go_to_the_robot_and_the_camera_service() -> None:
    from vlacell.robot.twin.model import TwinModelConfig
    from vlacell.tools.launch import CellPlan, service_args

    robot = service_args("robot", CellPlan(twin_cameras="reference"))
    backend = json.loads(robot[robot.index("--backend") + 1])
    assert TwinModelConfig.model_validate(backend["model"]) == TwinModelConfig.reference_cell()
    assert service_args("camera", CellPlan(twin_cameras="reference"))[1].endswith("twin_reference.yaml")
    assert "--backend" not in service_args("robot", CellPlan())  # positive control: the default twin
    assert service_args("camera", CellPlan())[1].endswith("twin.yaml")
    with pytest.raises(ValueError, match="default or reference"):
        CellPlan(twin_cameras="fancy")
