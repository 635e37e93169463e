"""``fleetmap view`` in a real browser: headless Chromium (Debian's package) driven by
Playwright loads the page from the real view, which follows a stand-in fleet over real zenoh
sessions on loopback (router, merge-server and robot streams, velocity commands and command
queries collected where a robot would receive them).

Pixels are read from screenshots of the map canvas and compared with the global map's cells;
steering is checked where it lands, on zenoh. With CI=true a missing browser fails the run;
elsewhere these tests skip and say why.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from fleetmap.devtools.loopback import wait_until
from fleetmap.devtools.synthetic.view_fleet import KEYS, StandInFleet, sample_grid
from fleetmap.view.command import RunningView, start_view
from fleetmap.view.feed import FleetFeed
from protocol.grid import OccupancyGrid
from protocol.session import close_quietly
from tests.conftest import SessionFactory

CHROMIUM = os.environ.get("FLEETMAP_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TOKEN = "test-token-0123456789abcdef"
SCALE, LEFT, TOP = 3, 10, 10  # the view the pixel tests set: 3 px per cell


def _browser_missing() -> str | None:
    if not Path(CHROMIUM).exists() and shutil.which(CHROMIUM) is None:
        return f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run does)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (a dev dependency: make venv)"
    return None


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    why = _browser_missing()
    if why is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"browser tests cannot run in CI: {why}")
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def fleet(open_session: SessionFactory, router_endpoint: str) -> Iterator[StandInFleet]:
    open_session(mode="router", listen=[router_endpoint])
    f = StandInFleet(open_session(mode="client", connect=[router_endpoint]))
    f.poses["r1"] = (1.0, 1.0, 0.5)
    f.map_poses["r1"] = (0.0, 0.0, 0.0)
    f.map_poses["r2"] = (0.5, 0.2, 1.0)
    f.publish_global(sample_grid())
    f.publish_robot_map("r2", sample_grid(120, 100, 5))
    f.start()
    yield f
    f.close()


@pytest.fixture
def view(
    open_session: SessionFactory, router_endpoint: str, fleet: StandInFleet
) -> Iterator[RunningView]:
    session = open_session(mode="client", connect=[router_endpoint])
    v = start_view(session, KEYS, "127.0.0.1", 0, token=TOKEN)
    yield v
    v.close()
    close_quietly(session)


def open_page(browser: Any, url: str) -> Any:
    # bypass_csp: the page's Content-Security-Policy forbids eval, which Playwright's
    # wait_for_function needs; the page itself never evaluates strings
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, bypass_csp=True)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(url)
    page.wait_for_function("window.fleetmap && window.fleetmap.state.connected", timeout=10_000)
    return page


def wait_for_map(page: Any, seq: int) -> None:
    page.wait_for_function(f"(fleetmap.state.layers.global || {{}}).seq === {seq}", timeout=10_000)


def fixed_view(page: Any) -> None:
    frames = page.evaluate("fleetmap.stats.frames")
    page.evaluate(f"fleetmap.setView({SCALE}, {LEFT}, {TOP})")
    page.wait_for_function(f"fleetmap.stats.frames > {frames}")


def canvas_pixels(page: Any) -> np.ndarray:
    png = page.locator("#map").screenshot()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img[:, :, ::-1].astype(int)  # RGB


def expected_rgb(v: int) -> tuple[int, int, int]:
    """The page's colours: unknown blue-grey, free (<= 25 %) white, occupied (>= 65 %) near
    black, grey in between."""
    if v < 0:
        return (200, 204, 210)
    if v <= 25:
        return (254, 254, 254)
    if v >= 65:
        return (20, 20, 20)
    g = round(254 - (v - 25) * 234 / 40)
    return (g, g, g)


def cell_centre(grid: OccupancyGrid, col: int, row: int) -> tuple[int, int]:
    """Screen pixel (x, y) at the centre of cell (col, row) under :func:`fixed_view`."""
    return LEFT + SCALE * col + SCALE // 2, TOP + SCALE * (grid.height - 1 - row) + SCALE // 2


def world_px(grid: OccupancyGrid, x: float, y: float) -> tuple[float, float]:
    u, v = (x - grid.origin_x) / grid.resolution, (y - grid.origin_y) / grid.resolution
    return LEFT + SCALE * u, TOP + SCALE * (grid.height - v)


def hex_rgb(color: str) -> tuple[int, int, int]:
    return int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16)


def mismatched_cells(
    page: Any, grid: OccupancyGrid, avoid: list[tuple[float, float]]
) -> tuple[int, int]:
    img = canvas_pixels(page)
    checked = bad = 0
    for row in range(0, grid.height, 3):
        for col in range(0, grid.width, 3):
            x, y = cell_centre(grid, col, row)
            if any(math.hypot(x - ax, y - ay) < 45 for ax, ay in avoid):
                continue  # robot marker, heading and label
            checked += 1
            if np.abs(img[y, x] - expected_rgb(int(grid.data[row, col]))).max() > 2:
                bad += 1
    return checked, bad


def test_the_map_canvas_shows_the_global_map_and_robots_where_the_fleet_says(
    browser: Any, view: RunningView, fleet: StandInFleet, tmp_path: Path
) -> None:
    page = open_page(browser, view.operator_url or "")
    wait_for_map(page, fleet.enc.seq)
    page.wait_for_function("(fleetmap.state.poses.r1 || {}).fleet")
    fixed_view(page)
    grid = fleet.grid
    assert grid is not None
    marker = world_px(grid, *fleet.poses["r1"][:2])
    checked, bad = mismatched_cells(page, grid, [marker])
    assert checked > 5000 and bad == 0, f"{bad} of {checked} cells drawn in the wrong colour"
    # the robot's marker sits at its fleet pose, its heading line points along theta
    color = hex_rgb(page.get_attribute('.robot[data-id="r1"]', "data-color"))
    img = canvas_pixels(page)
    mx, my = round(marker[0]), round(marker[1])
    assert np.abs(img[my, mx] - color).max() <= 2
    th = fleet.poses["r1"][2]
    ahead = img[round(my - 11 * math.sin(th)), round(mx + 11 * math.cos(th))]
    behind = img[round(my + 11 * math.sin(th)), round(mx - 11 * math.cos(th))]
    assert np.abs(ahead - color).max() <= 40 and np.abs(behind - color).max() > 40
    shot = tmp_path / "view.png"
    page.screenshot(path=str(shot))
    assert cv2.imread(str(shot)).shape == (800, 1280, 3)
    assert page.errors == [] and page.evaluate("fleetmap.stats.errors || 0") == 0


def test_a_tile_change_is_drawn_without_reloading_the_map(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    page = open_page(browser, view.url)
    wait_for_map(page, fleet.enc.seq)
    fixed_view(page)
    assert fleet.grid is not None
    data = fleet.grid.data.copy()
    data[150:158, 40:60] = 100  # free -> occupied, inside two 32-cell tiles
    grid = OccupancyGrid(data, 0.05, -5.0, -3.0)
    fleet.publish_global(grid)
    wait_for_map(page, fleet.enc.seq)
    last = page.evaluate("fleetmap.stats.lastMap")
    assert last["full"] is False and 1 <= last["rects"] <= 4, last
    x, y = cell_centre(grid, 50, 154)
    assert wait_until(lambda: canvas_pixels(page)[y, x].max() < 40, 15.0)
    checked, bad = mismatched_cells(page, grid, [world_px(grid, *fleet.poses["r1"][:2])])
    assert checked > 5000 and bad == 0
    assert page.evaluate("fleetmap.stats.latencies.length") >= 1  # measured from its stamp


def test_holding_w_drives_the_selected_robot_and_releasing_stops_it(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    page = open_page(browser, view.operator_url or "")
    page.wait_for_selector('.robot[data-id="r1"]')
    page.click('.robot[data-id="r1"]')
    assert not page.is_disabled("#estop")
    page.keyboard.down("w")
    assert wait_until(lambda: sum(c.vx > 0 for c in fleet.received.velocities("r1")) >= 5, 15.0)
    cmds = fleet.received.velocities("r1")
    assert all(c.vy == 0 and c.wz == 0 and c.source == "view" for c in cmds)
    assert all(0 <= c.vx <= view.server.limits.linear for c in cmds)
    page.keyboard.up("w")
    assert wait_until(lambda: fleet.received.velocities("r1")[-1].vx == 0.0, 15.0)
    # three more of the page's 10 Hz ticks: nothing but the stop arrives after the release
    ticks = page.evaluate("fleetmap.stats.ticks")
    page.wait_for_function(f"fleetmap.stats.ticks >= {ticks + 3}")

    def stops_after_last_drive() -> int:
        got = fleet.received.velocities("r1")
        return len(got) - max(i for i, c in enumerate(got) if c.vx > 0) - 1

    # the stop, repeated (the page has sent them; they reach the robot a moment later)
    assert wait_until(lambda: stops_after_last_drive() >= 3, 15.0)
    after = fleet.received.velocities("r1")
    last_drive = max(i for i, c in enumerate(after) if c.vx > 0)
    assert all(c.vx == c.vy == c.wz == 0.0 for c in after[last_drive + 1 :])
    assert fleet.received.velocities("r2") == []
    assert fleet.received.errors == []


def test_losing_focus_or_the_connection_stops_the_robot(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    page = open_page(browser, view.operator_url or "")
    page.wait_for_selector('.robot[data-id="r1"]')
    page.click('.robot[data-id="r1"]')

    def driving() -> bool:
        v = fleet.received.velocities("r1")
        return bool(v) and v[-1].vx > 0

    def stopped() -> bool:
        v = fleet.received.velocities("r1")
        return bool(v) and v[-1].vx == 0.0

    page.keyboard.down("w")
    assert wait_until(driving, 15.0)
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    assert wait_until(stopped, 15.0)
    page.keyboard.up("w")
    page.keyboard.down("d")  # strafe right while the socket goes away
    assert wait_until(lambda: (v := fleet.received.velocities("r1")) and v[-1].vy < 0, 15.0)
    page.context.close()
    assert wait_until(stopped, 15.0)
    assert wait_until(lambda: view.server.counters["stops"] >= 2, 15.0)


def test_a_silent_robot_turns_red_and_unplaced_robots_show_their_own_map(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    page = open_page(browser, view.url)
    page.wait_for_selector('.robot[data-id="r2"]')
    assert "stale" not in (page.get_attribute('.robot[data-id="r2"]', "class") or "")
    page.wait_for_selector('#own-maps figure[data-id="r2"]')
    assert page.locator('#own-maps figure[data-id="r1"]').count() == 0  # r1 is placed
    fleet.silence("r2")
    page.wait_for_selector('.robot[data-id="r2"].stale', timeout=15_000)
    red = page.eval_on_selector('.robot[data-id="r2"]', "e => getComputedStyle(e).color")
    assert red == "rgb(201, 42, 42)"
    assert "stale" not in (page.get_attribute('.robot[data-id="r1"]', "class") or "")
    fleet.place("r2", True)  # placed: its own map leaves the sidebar
    page.wait_for_selector('#own-maps figure[data-id="r2"]', state="detached", timeout=10_000)


def test_a_view_only_browser_has_no_drive_controls_and_forged_messages_move_nothing(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    viewer = open_page(browser, view.url)
    assert viewer.evaluate("fleetmap.state.role") == "viewer"
    buttons = viewer.locator("button.drive")
    assert buttons.count() >= 8
    assert all(buttons.nth(i).is_disabled() for i in range(buttons.count()))
    assert viewer.is_visible("#viewonly")
    viewer.wait_for_selector('.robot[data-id="r1"]')
    viewer.keyboard.down("w")
    # forged: the page's own socket, and a fresh one with a wrong token
    forged = """async () => {
        const send = (ws) => {
            ws.send(JSON.stringify({t: "drive", robot: "r1", vx: 0.27, vy: 0, wz: 0}));
            ws.send(JSON.stringify({t: "cmd", robot: "r1", verb: "estop", id: 1}));
            ws.send(JSON.stringify({t: "cmd", robot: "*", verb: "rearm", id: 2}));
        };
        send(fleetmap.state.ws);
        const ws = new WebSocket(`ws://${location.host}/ws`);
        await new Promise((ok) => ws.onopen = ok);
        ws.send(JSON.stringify({t: "hello", token: "not-the-token-at-all"}));
        send(ws);
    }"""
    viewer.evaluate(forged)
    assert wait_until(lambda: view.server.counters["denied"] >= 6, 15.0)
    # an operator's command after the forged ones arrives; nothing forged arrived before it
    operator = open_page(browser, view.operator_url or "")
    operator.evaluate('fleetmap.state.ws.send(JSON.stringify({t: "drive", robot: "r1", vx: 0.11}))')
    assert wait_until(lambda: any(c.vx == 0.11 for c in fleet.received.velocities("r1")), 15.0)
    assert [c.vx for c in fleet.received.velocities("r1")][:1] == [0.11]
    assert fleet.received.commands == []
    assert view.server.counters["bad_tokens"] == 1
    viewer.keyboard.up("w")


def test_estop_buttons_reach_one_robot_and_every_robot(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    page = open_page(browser, view.operator_url or "")
    page.wait_for_selector('.robot[data-id="r2"]')
    page.click('.robot[data-id="r2"]')
    page.click("#estop")
    assert wait_until(lambda: fleet.received.commands == ["r2:estop"], 15.0)
    page.wait_for_function("document.getElementById('reply').textContent.includes('ok')")
    page.click("#estop-all")
    assert wait_until(lambda: sorted(fleet.received.commands[1:]) == ["r1:estop", "r2:estop"], 15.0)
    page.click("#rearm")
    assert wait_until(lambda: fleet.received.commands[-1:] == ["r2:rearm"], 15.0)


def test_explore_buttons_start_and_stop_one_robot_and_every_robot(
    browser: Any, view: RunningView, fleet: StandInFleet
) -> None:
    page = open_page(browser, view.operator_url or "")
    page.wait_for_selector('.robot[data-id="r2"]')
    page.click('.robot[data-id="r2"]')
    page.click("#explore-start")
    # the robot's explore verb with the action, then the server's, for that robot only
    assert wait_until(
        lambda: fleet.received.commands == ["r2:explore:start", "global:explore:start:r2"], 15.0
    )
    page.wait_for_function("document.getElementById('reply').textContent.includes('ok')")
    assert "explore start" in page.text_content("#reply")
    page.click("#explore-stop-all")
    assert wait_until(
        lambda: (
            sorted(fleet.received.commands[2:])
            == ["global:explore:stop:all", "r1:explore:stop", "r2:explore:stop"]
        ),
        15.0,
    )
    page.click("#explore-home")
    assert wait_until(lambda: fleet.received.commands[-2:-1] == ["r2:explore:home"], 15.0)
    page.click("#explore-start-all")
    assert wait_until(lambda: "global:explore:start:all" in fleet.received.commands, 15.0)
    # the view counts a command once its replies are in: a moment after the robot has it
    assert wait_until(lambda: view.server.counters["explore_start"] == 2, 15.0)
    assert view.server.counters["denied"] == 0
    # a view-only browser: the buttons are off and a forged explore message starts nothing
    before = len(fleet.received.commands)
    viewer = open_page(browser, view.url)
    assert viewer.is_disabled("#explore-start") and viewer.is_disabled("#explore-start-all")
    viewer.evaluate(
        'fleetmap.state.ws.send(JSON.stringify({t: "explore", action: "start", robot: "*", id: 9}))'
    )
    assert wait_until(lambda: view.server.counters["denied"] == 1, 15.0)
    # an operator's message after the forged one arrives, nothing forged before it
    page.click("#explore-stop")
    assert wait_until(lambda: "r2:explore:stop" in fleet.received.commands[before:], 15.0)
    assert fleet.received.commands[before] == "r2:explore:stop"
    assert page.errors == [] and viewer.errors == []


def test_a_read_only_view_refuses_even_the_token(
    browser: Any, open_session: SessionFactory, router_endpoint: str, fleet: StandInFleet
) -> None:
    session = open_session(mode="client", connect=[router_endpoint])
    v = start_view(session, KEYS, "127.0.0.1", 0, token=TOKEN, can_steer=False)
    try:
        assert v.operator_url is None
        page = open_page(browser, f"{v.url}?token={TOKEN}")
        assert page.evaluate("fleetmap.state.role") == "viewer"
        page.evaluate('fleetmap.state.ws.send(JSON.stringify({t: "drive", robot: "r1", vx: 0.2}))')
        assert wait_until(lambda: v.server.counters["denied"] == 1, 15.0)
        assert isinstance(v.feed, FleetFeed) and v.feed.counters["cmd_vel_out"] == 0
    finally:
        v.close()


def test_the_page_and_nothing_else_is_served(view: RunningView, fleet: StandInFleet) -> None:
    import urllib.error
    import urllib.request

    with urllib.request.urlopen(view.url, timeout=5) as r:
        html = r.read().decode()
        assert r.headers["Content-Type"].startswith("text/html")
        assert "default-src 'self'" in r.headers["Content-Security-Policy"]
    assert "view.js" in html and "http://" not in html and "https://" not in html
    for name in ("view.js", "view.css"):  # no file from elsewhere
        with urllib.request.urlopen(view.url + name, timeout=5) as r:
            body = r.read()
            assert body and b"http://" not in body and b"https://" not in body
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(view.url + "../etc/passwd", timeout=5)
    assert e.value.code == 404
    e.value.close()
