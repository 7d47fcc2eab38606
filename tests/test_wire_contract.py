"""The topic table is the wire contract: every service, run as it starts, publishes and subscribes exactly what
the table's ``publishers`` / ``subscribers`` say of its identity (the recorder records the whole cell besides).
The router's access control is generated from the same rows (``vlacell.core.acl``), so a drift here would open
or close a hole."""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from tests.harness.inproc import in_process
from vlacell.contracts.topics import ANYONE, IDENTITIES, TOPICS

REPO = Path(__file__).resolve().parents[1]
TWIN_CAMERAS = REPO / "services" / "camera" / "vlacell" / "camera" / "examples" / "twin.yaml"


def _camera(cell: str, tmp: Path) -> tuple[Any, Any, Any]:
    from vlacell.camera.api import make_router
    from vlacell.camera.service import CameraService
    from vlacell.camera.settings import CameraSettings

    settings = CameraSettings(cell=cell, http_port=0, config_file=TWIN_CAMERAS)
    service = CameraService(settings)
    return service, settings, make_router(service)


def _policy(cell: str, tmp: Path) -> tuple[Any, Any, Any]:
    from vlacell.policy.api import make_router
    from vlacell.policy.service import PolicyService
    from vlacell.policy.settings import PolicySettings

    settings = PolicySettings(cell=cell, http_port=0)  # the scripted expert: frames, state and the scene
    service = PolicyService(settings)
    return service, settings, make_router(service)


def _recorder(cell: str, tmp: Path) -> tuple[Any, Any, Any]:
    from vlacell.recorder.api import make_router
    from vlacell.recorder.service import RecorderService
    from vlacell.recorder.settings import RecorderSettings

    settings = RecorderSettings(cell=cell, http_port=0, recordings_dir=tmp)
    service = RecorderService(settings)
    return service, settings, make_router(service)


def _console(cell: str, tmp: Path) -> tuple[Any, Any, Any]:
    from vlacell.console.api import make_router
    from vlacell.console.service import ConsoleService
    from vlacell.console.settings import ConsoleSettings

    settings = ConsoleSettings(cell=cell, http_port=0, services_poll_s=60.0)
    service = ConsoleService(settings)
    return service, settings, make_router(service)


def _robot(cell: str, tmp: Path) -> tuple[Any, Any, Any]:
    from vlacell.robot.api import make_router
    from vlacell.robot.service import RobotService
    from vlacell.robot.settings import RobotSettings

    settings = RobotSettings(cell=cell, http_port=0)  # the twin, cameras published
    service = RobotService(settings)
    return service, settings, make_router(service)


SERVICES: dict[str, Callable[[str, Path], tuple[Any, Any, Any]]] = {
    "camera": _camera, "policy": _policy, "recorder": _recorder, "console": _console, "robot": _robot,
}  # fmt: skip


def test_every_identity_in_the_table_is_known_and_every_topic_has_a_publisher() -> None:
    for t in TOPICS.values():
        assert t.publishers, f"{t.name} has no publisher in the table"
        assert (t.publishers | t.subscribers) - {ANYONE} <= IDENTITIES, t.name


@pytest.mark.parametrize("identity", sorted(SERVICES))
async def test_each_service_declares_exactly_what_the_table_says(
    identity: str, cell: str, tmp_path: Path
) -> None:
    service, settings, router = SERVICES[identity](cell, tmp_path)
    async with in_process(service, settings, router) as inproc:
        await asyncio.sleep(
            0.2
        )  # services declare at start; give late declarations (camera sources) a moment
        published, subscribed = inproc.runtime.bus.declared()
    may_publish = {n for n, t in TOPICS.items() if identity in t.publishers or ANYONE in t.publishers}
    may_subscribe = {n for n, t in TOPICS.items() if identity in t.subscribers or ANYONE in t.subscribers}
    assert published <= may_publish, f"{identity} publishes what the table does not give it"
    assert subscribed <= may_subscribe, f"{identity} subscribes to what the table does not give it"
    named_publisher = {n for n, t in TOPICS.items() if identity in t.publishers}
    named_subscriber = {n for n, t in TOPICS.items() if identity in t.subscribers}
    assert named_publisher <= published, f"the table says {identity} publishes {named_publisher - published}"
    assert named_subscriber <= subscribed, (
        f"the table says {identity} subscribes {named_subscriber - subscribed}"
    )
