"""The console in a real headless browser (Debian's Chromium driven by Playwright) against a running twin cell
(robot, camera, policy, recorder and console, each its own process, as ``vlacell up`` starts them), on the
secure path: every control plane needs the cell's bearer token, which the page asks for once.

Measured from the robot's own state (its HTTP ``/state``, the latest ``RobotState``): keyboard and a synthetic
gamepad move the TCP the way they were told, the deadman stops the arm when the page closes, the socket drops or
the page loses focus, the e-stop latches and the page shows it, and the Start / Stop buttons record an episode
that downloads and (with the policy extra) exports to a LeRobot dataset that loads.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urljoin

import httpx
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, sync_playwright

from tests.conftest import REPO
from vlacell.contracts.ports import SERVICES
from vlacell.contracts.topics import ROBOT_STATE
from vlacell.core.bus import Bus
from vlacell.tools.launch import Cell, CellPlan

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]

#: the robot's watchdog (its default): no fresh command for this long and it ramps the arm to zero
WATCHDOG_S = 0.100
#: the teleop speed on this cell (the scripted expert's twin scale: 0.15 m/s per unit of action)
TELEOP_MPS = 0.15
SCREENSHOT = REPO / "docs" / "console.png"
TOKEN = "browser-test-token-0123456789abcdef"


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail("no Chromium: scripts/setup.sh browser installs Debian's (no browser is downloaded)")
    return path


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    root = tmp_path_factory.mktemp("console-cell")
    token = root / "http_token"
    token.write_text(TOKEN + "\n")
    services = (*SERVICES, "console")
    plan = CellPlan(cell=f"console{os.getpid()}", services=services, http_ports={}, log_dir=root / "logs",
                    recordings_dir=root / "recordings",
                    extra_args={name: ("--http-token-file", str(token)) for name in services})  # fmt: skip
    running = Cell(plan)
    try:
        running.start()
        running.wait_ready(180)
        yield running
    finally:
        running.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        launched = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        yield launched
        launched.close()


class StateWatch:
    """Every ``robot.state`` as it arrives on the bus, stamped with this process's monotonic clock on Zenoh's
    delivery thread: the deadman's instrument (an HTTP poll adds the robot's event loop to what is timed)."""

    def __init__(self, cell: Cell) -> None:
        self.arrivals: list[tuple[float, tuple[float, float, float]]] = []
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="state-watch", daemon=True)
        self._thread.start()
        self.bus = Bus(cell.bus_settings(), cell=cell.plan.cell, service="tester")
        asyncio.run_coroutine_threadsafe(self.bus.open(), self._loop).result(30)
        self.bus.subscribe(ROBOT_STATE, callback=self._arrived)

    def _arrived(self, received: Any) -> None:
        with self._lock:
            self.arrivals.append((time.monotonic(), received.message.applied_linear_mps))

    def first_still_after(self, t0: float, timeout_s: float = 5.0) -> float:
        """Seconds from ``t0`` to the first state that arrived after it with no linear motion applied."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                hit = next((t for t, v in self.arrivals if t >= t0 and max(abs(x) for x in v) < 1e-6), None)
            if hit is not None:
                return hit - t0
            time.sleep(0.01)
        raise AssertionError(f"the arm was still commanded to move {timeout_s:.0f} s later")

    def close(self) -> None:
        asyncio.run_coroutine_threadsafe(self.bus.close(), self._loop).result(30)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)


@pytest.fixture(scope="module")
def watch(cell: Cell) -> Iterator[StateWatch]:
    instrument = StateWatch(cell)
    yield instrument
    instrument.close()


class Robot:
    """The robot's control plane, as the test's measuring instrument."""

    def __init__(self, url: str) -> None:
        self.http = httpx.Client(base_url=url, timeout=10, headers={"authorization": f"Bearer {TOKEN}"})

    def state(self) -> dict[str, Any]:
        response = self.http.get("/state")
        response.raise_for_status()
        body: dict[str, Any] = response.json()
        return body

    def tcp(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        return np.array(self.state()["tcp_position_m"])

    def wait(
        self, what: str, test: Callable[[dict[str, Any]], bool], timeout_s: float = 10.0
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.state()
            if test(state):
                return state
            time.sleep(0.02)
        raise AssertionError(f"the robot never got to: {what} (last state {self.state()})")


@pytest.fixture
def robot(cell: Cell) -> Iterator[Robot]:
    instrument = Robot(cell.launched["robot"].url)
    yield instrument
    instrument.http.post("/estop/reset")  # leave the cell as it was for the next test
    instrument.http.post("/authority", json={"authority": "policy"})
    instrument.http.close()


@pytest.fixture
def open_page(browser: Browser, cell: Cell) -> Iterator[Callable[..., Page]]:
    contexts = []

    def open_(init_script: str | None = None, token: str | None = TOKEN) -> Page:
        context = browser.new_context(viewport={"width": 1440, "height": 900})
        contexts.append(context)
        if init_script:
            context.add_init_script(init_script)
        page = context.new_page()
        # the page asks for the cell's token the first time a control needs it
        page.on("dialog", lambda dialog: dialog.accept(token) if token else dialog.dismiss())
        page.goto(cell.launched["console"].url + "/")
        page.wait_for_selector("#services li[data-ready='true']")
        return page

    yield open_
    for context in contexts:
        context.close()
    # the next test starts with no teleop link open: the console has noticed every closed socket
    state_url = cell.launched["console"].url + "/api/state"
    deadline = time.monotonic() + 10
    while httpx.get(state_url, timeout=5).json()["teleop"]["connected"]:
        assert time.monotonic() < deadline, "the console kept a closed page's teleop link"
        time.sleep(0.05)


def take_control(page: Page, robot: Robot) -> None:
    page.click("#take")
    page.wait_for_selector("#teleop-link.ok")
    robot.wait("teleop authority", lambda s: s["authority"] == "teleop")
    page.wait_for_selector("#give:not([hidden])")


def drive(page: Page, key: str, seconds: float) -> None:
    page.keyboard.down(key)
    page.wait_for_timeout(seconds * 1000)
    page.keyboard.up(key)


def test_the_page_shows_the_cell_live(open_page: Callable[..., Page], robot: Robot) -> None:
    page = open_page()
    for name in SERVICES:  # every service ready, as its /readyz says
        page.wait_for_selector(f"#services li[data-service='{name}'][data-ready='true']", timeout=15_000)
    page.wait_for_selector("img[data-camera='top']")
    page.wait_for_function("document.querySelectorAll('img[data-camera]').length === 3", timeout=15_000)
    stats = page.evaluate(
        """async () => {
            const out = {};
            for (const img of document.querySelectorAll('img[data-camera]')) {
                for (let i = 0; i < 100 && !img.naturalWidth; i++) await new Promise(r => setTimeout(r, 100));
                const c = document.createElement('canvas');
                c.width = img.naturalWidth; c.height = img.naturalHeight;
                const g = c.getContext('2d');
                g.drawImage(img, 0, 0);
                const d = g.getImageData(0, 0, c.width, c.height).data;
                let sum = 0, sq = 0, n = 0;
                for (let k = 0; k < d.length; k += 4) { const v = d[k + 1]; sum += v; sq += v * v; n++; }
                out[img.dataset.camera] = {w: c.width, h: c.height, std: Math.sqrt(sq / n - (sum / n) ** 2)};
            }
            return out;
        }"""
    )
    assert set(stats) == {"top", "side", "wrist"}
    for name, s in stats.items():
        assert s["w"] > 0 and s["h"] > 0, name
        assert s["std"] > 5.0, f"the {name} image is blank: {s}"
    tcp = robot.tcp()
    page.wait_for_function(f"document.getElementById('tcp').textContent.startsWith('{tcp[0] * 1000:.0f}')")
    assert page.inner_text("#authority") == "POLICY" and page.inner_text("#safety") == "safety ok"


def test_keyboard_teleop_moves_the_tcp_as_commanded_and_stops_on_release(
    open_page: Callable[..., Page], robot: Robot
) -> None:
    page = open_page()
    take_control(page, robot)
    start = robot.tcp()
    drive(page, "w", 0.6)  # W: forward (+x)
    robot.wait("stopped after release", lambda s: max(abs(v) for v in s["applied_linear_mps"]) < 1e-6, 2.0)
    moved = robot.tcp() - start
    assert moved[0] > 0.03 and abs(moved[1]) < 0.01 and abs(moved[2]) < 0.01, moved
    start = robot.tcp()
    drive(page, "d", 0.6)  # D: to the robot's right (-y)
    drive(page, "r", 0.4)  # R: up (+z)
    moved = robot.tcp() - start
    assert moved[1] < -0.03 and moved[2] > 0.02 and abs(moved[0]) < 0.01, moved
    assert robot.state()["mode"] == "twist"


@pytest.mark.parametrize(
    "how",
    ["close-page", "drop-socket", "lose-focus"],
)
def test_the_deadman_stops_the_arm_within_the_watchdog_time(
    open_page: Callable[..., Page],
    robot: Robot,
    watch: StateWatch,
    how: str,
    record_property: Callable[[str, object], None],
) -> None:
    page = open_page()
    take_control(page, robot)
    page.keyboard.down("w")
    robot.wait("moving at the teleop speed", lambda s: s["applied_linear_mps"][0] > 0.9 * TELEOP_MPS, 3.0)
    acts: dict[str, Callable[[], object]] = {
        "close-page": page.close,
        "drop-socket": lambda: page.evaluate("state.teleop.close()"),
        "lose-focus": lambda: page.evaluate("window.dispatchEvent(new Event('blur'))"),
    }
    acts[how]()  # returns once the browser has closed the page, dropped the socket or run the blur handler
    seconds = watch.first_still_after(time.monotonic())
    record_property("stop_ms", round(seconds * 1000, 1))  # in the JUnit XML (--junitxml) for the figures
    # The console stops the arm at once: a zero twist that expires on arrival, so the robot's deadman stop (its
    # stop deceleration, 10 m/s^2: 15 ms from the teleop speed) follows on its next tick. Nothing waits for a timeout.
    assert seconds < WATCHDOG_S, f"{how}: the arm was still commanded to move {seconds * 1000:.0f} ms later"
    if how == "lose-focus":  # the page, still open, sends nothing more while it has no focus
        page.wait_for_timeout(300)
        assert max(abs(v) for v in robot.state()["applied_linear_mps"]) < 1e-6
        page.keyboard.up("w")


def test_the_estop_latches_the_page_shows_it_and_reset_clears_it(
    open_page: Callable[..., Page], robot: Robot
) -> None:
    page = open_page()
    take_control(page, robot)
    page.keyboard.down("w")
    robot.wait("moving", lambda s: s["applied_linear_mps"][0] > 0.05, 3.0)
    page.click("#estop")
    robot.wait("latched", lambda s: s["estop_latched"] and s["mode"] == "estop", 2.0)
    page.wait_for_selector("#safety.bad")
    assert page.inner_text("#safety") == "E-STOP LATCHED"
    assert page.is_visible("#estop-reset")
    page.wait_for_timeout(300)
    assert max(abs(v) for v in robot.state()["applied_linear_mps"]) < 1e-6, "teleop cannot move a stopped arm"
    page.keyboard.up("w")
    page.click("#estop-reset")
    robot.wait("cleared", lambda s: not s["estop_latched"], 2.0)
    page.wait_for_selector("#estop-reset", state="hidden")
    drive(page, "s", 0.3)  # positive control: teleop moves the arm again after the reset
    assert robot.state()["mode"] == "twist"


def test_without_the_token_the_page_cannot_take_the_arm_but_can_stop_it(
    open_page: Callable[..., Page], robot: Robot, cell: Cell
) -> None:
    page = open_page(token=None)
    page.click("#take")
    page.wait_for_selector("#teleop-link.bad")
    assert "401" in page.inner_text("#teleop-link")
    assert robot.state()["authority"] == "policy"
    anonymous = httpx.post(cell.launched["robot"].url + "/estop/reset", timeout=10)
    assert anonymous.status_code == 401, (
        "positive control for the open e-stop below: the reset needs the token"
    )
    page.click("#estop")  # stopping is everyone's right
    robot.wait("latched", lambda s: s["estop_latched"], 3.0)


SYNTHETIC_PAD = """
window.__pad = { id: "synthetic pad (standard)", connected: true, mapping: "standard", index: 0,
  axes: [0, -1, 0, 0], buttons: Array.from({ length: 17 }, () => ({ pressed: false, value: 0 })) };
navigator.getGamepads = () => [window.__pad];
"""


def test_a_synthetic_gamepad_drives_the_arm_and_works_the_gripper(
    open_page: Callable[..., Page], robot: Robot
) -> None:
    page = open_page(SYNTHETIC_PAD)
    assert "synthetic pad" in page.inner_text("#teleop-input")
    start = robot.tcp()
    take_control(page, robot)  # the left stick is held up from the start: forward as soon as the arm is ours
    page.wait_for_timeout(600)
    page.evaluate("window.__pad.axes[1] = 0")
    robot.wait("stopped", lambda s: max(abs(v) for v in s["applied_linear_mps"]) < 1e-6, 2.0)
    moved = robot.tcp() - start
    assert moved[0] > 0.03 and abs(moved[1]) < 0.01, moved
    assert robot.state()["gripper_position_m"] > 0.02, "open to begin with"
    page.evaluate("window.__pad.buttons[0] = { pressed: true, value: 1 }")  # A: close
    robot.wait("gripper closed", lambda s: s["gripper_position_m"] < 0.005, 3.0)
    page.evaluate("window.__pad.buttons[0] = { pressed: false, value: 0 }")
    page.wait_for_timeout(200)
    page.evaluate("window.__pad.buttons[0] = { pressed: true, value: 1 }")  # A again: open
    robot.wait("gripper open", lambda s: s["gripper_position_m"] > 0.02, 3.0)


def test_start_and_stop_buttons_record_a_teleop_episode_that_downloads(
    open_page: Callable[..., Page], robot: Robot, tmp_path: Path
) -> None:
    page = open_page()
    take_control(page, robot)
    page.fill("#task", "Pick up the green cube and put it in the blue box.")
    page.fill("#seed", "5")
    page.click("#start")
    page.wait_for_selector("#episode-running:not([hidden])")
    episode_id = page.inner_text("#episode-id")
    assert episode_id.startswith("ep-")
    page.keyboard.down("w")  # drive forward from when the twin's reset for the episode lets the twist through
    robot.wait("applying the teleop twist after the episode's reset",
               lambda s: float(np.linalg.norm(s["applied_linear_mps"])) > 0.01)  # fmt: skip
    page.wait_for_timeout(800)
    page.keyboard.up("w")
    page.keyboard.press(" ")  # close the gripper
    page.wait_for_timeout(700)
    page.click("#stop-success")
    page.wait_for_selector("#episode-form:not([hidden])")
    row = page.wait_for_selector(f"tr[data-episode='{episode_id}'] a", timeout=10_000)
    assert row is not None
    assert "success" in page.inner_text(f"tr[data-episode='{episode_id}']")
    href = row.get_attribute("href")
    assert href is not None
    response = page.request.get(urljoin(page.url, href))
    assert response.status == 200 and response.body().startswith(b"\x89MCAP0\r\n")
    (tmp_path / f"{episode_id}.mcap").write_bytes(response.body())
    _exports_to_a_dataset_that_loads(tmp_path / f"{episode_id}.mcap", tmp_path / "dataset")


def _exports_to_a_dataset_that_loads(mcap: Path, dataset: Path) -> None:
    """``vlacell export`` of the teleop episode; with the policy extra, LeRobot loads it and its actions are the
    applied twist in units of the robot's mapping (forward: +x, about +1)."""
    done = subprocess.run(
        [sys.executable, "-m", "vlacell.tools.cli", "export", str(mcap), "--to", str(dataset), "--fps", "10",
         "--image-size", "32x32", "--no-video", "--camera", "top=observation.images.camera1",
         "--camera", "wrist=observation.images.camera3"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "episodes written: 1" in done.stdout + done.stderr
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset  # type: ignore[import-untyped]
    except ImportError:
        return  # the fast lane has no policy extra: the export itself ran above
    ds = LeRobotDataset(f"local/{dataset.name}", root=dataset)
    actions = np.stack([ds.hf_dataset[i]["action"].numpy() for i in range(len(ds))])
    assert ds.meta.total_episodes == 1 and len(ds) > 10
    assert actions[:, 0].max() > 0.9, "full forward deflection is one unit of action"
    assert actions[:, 6].max() == 1.0, "the gripper closed"


def test_a_screenshot_of_the_real_page(open_page: Callable[..., Page], robot: Robot, tmp_path: Path) -> None:
    """The README's picture: the console of this cell under teleop, in an episode, after the episodes above.
    ``VLACELL_UPDATE_SCREENSHOTS=1`` writes it to ``docs/console.png``."""
    page = open_page()
    take_control(page, robot)
    page.click("#start")
    page.wait_for_selector("#episode-running:not([hidden])")
    drive(page, "a", 0.5)
    page.keyboard.down("w")
    page.wait_for_timeout(400)
    page.wait_for_function("document.querySelectorAll('img[data-camera]').length === 3")
    shot = tmp_path / "console.png"
    page.screenshot(path=str(shot), full_page=True)
    page.keyboard.up("w")
    page.click("#stop-aborted")
    page.wait_for_selector("#episode-form:not([hidden])")
    assert shot.stat().st_size > 50_000
    if os.environ.get("VLACELL_UPDATE_SCREENSHOTS") == "1":
        shutil.copyfile(shot, SCREENSHOT)
