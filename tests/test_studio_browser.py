"""The studio in a real browser: headless Chromium (Debian's package) driven by Playwright, a real
``planner-server`` with the embedded Maze2D artifacts and the studio as processes on free loopback
ports. The page is driven through its documented hooks (docs/studio.md): a demo drawn with mouse
events in world coordinates (``#map``'s ``data-world-bounds``), Run, "goal reached" in ``#status``,
the decisions streamed against the episode, no console errors, a screenshot; then bad inputs (a
visible error, the studio still serving), and a planner that dies mid-episode.

``make test`` installs Chromium when it is absent and the machine allows it (root, apt-get); the
test is skipped only when no Chromium is found outside CI, and fails in CI. Set
``MSTT_STUDIO_SCREENSHOT=PATH`` to keep the screenshot (docs/img/studio.png is made so).
"""
from __future__ import annotations

import importlib.util
import math
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
ROUTE_T1 = [(1.0, 1.0), (1.0, 4.0), (4.0, 4.0)]            # Maze2D T1's open route, corner to corner

if CHROMIUM is None or importlib.util.find_spec("playwright") is None:
    if os.environ.get("CI"):
        raise RuntimeError("the browser test needs Debian's chromium and Playwright for Python: 'make test' installs "
                           "both (apt-get install chromium; the 'test' extra)")
    pytest.skip("no chromium or no playwright here ('make test' installs them where apt-get and root are available)",
                allow_module_level=True)
from playwright.sync_api import expect, sync_playwright  # noqa: E402


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT))


def start_planner(endpoint: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "planner_server.cli", "--artifacts",
                             str(ROOT / "planner_server" / "embedded" / "maze2d"), "--connect", endpoint,
                             "--torch-threads", "1"], cwd=ROOT, env=_env(), stdout=open(log, "ab"),
                            stderr=subprocess.STDOUT)


def wait_planner(endpoint: str, timeout: float = 120.0) -> dict:
    from sim_client.planner_client import PlannerClient

    with PlannerClient("maze2d", [endpoint], wait_s=timeout) as pc:
        pc.wait_for_planner()
        return pc.info()


def stop(p: subprocess.Popen, kill: bool = False) -> None:
    if p.poll() is None:
        (p.kill if kill else p.terminate)()
    try:
        p.wait(15)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """A router (in this process), a real planner-server and the studio, on free loopback ports."""
    from shared.zenoh_config import free_port, open_router

    tmp = tmp_path_factory.mktemp("studio")
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(ep)
    planner = start_planner(ep, tmp / "planner.log")
    port = free_port()
    studio = subprocess.Popen([sys.executable, "-m", "sim_client.cli", "studio", "--connect", ep, "--port", str(port),
                               "--wait", "4", "--quiet"], cwd=ROOT, env=_env(), stdout=open(tmp / "studio.log", "ab"),
                              stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    state = {"endpoint": ep, "url": url, "planner": planner, "tmp": tmp}
    try:
        state["info"] = wait_planner(ep)
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(url + "health", timeout=2).read()
                break
            except OSError:
                if studio.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError("the studio did not start: " + (tmp / "studio.log").read_text()[-2000:])
                time.sleep(0.2)
        yield state
    finally:
        stop(studio)
        stop(state["planner"])
        router.close()


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, stack):
    ctx = browser.new_context(viewport={"width": 1180, "height": 760})
    pg = ctx.new_page()
    pg.console = []
    pg.on("console", lambda m: pg.console.append((m.type, m.text)))
    pg.on("pageerror", lambda e: pg.console.append(("pageerror", str(e))))
    pg.goto(stack["url"])
    expect(pg.locator("#map")).to_have_attribute("data-world-bounds", re.compile(r"^-?[\d.]+(,-?[\d.]+){3}$"),
                                                 timeout=60000)
    expect(pg.locator("#status")).to_contain_text("ready (", timeout=30000)
    yield pg
    ctx.close()


def to_px(page, canvas: str, x: float, y: float):
    """World coordinates -> the page's pixels, from the canvas's data-world-bounds (the hook)."""
    x0, y0, x1, y1 = (float(v) for v in page.get_attribute(canvas, "data-world-bounds").split(","))
    box = page.locator(canvas).bounding_box()
    return box["x"] + (x - x0) / (x1 - x0) * box["width"], box["y"] + (y1 - y) / (y1 - y0) * box["height"]


def draw(page, points, canvas="#map", per_leg=12):
    pts = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        pts += [(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t) for t in np.linspace(0, 1, per_leg + 1)[1:]]
    page.mouse.move(*to_px(page, canvas, *pts[0]))
    page.mouse.down()
    for p in pts[1:]:
        page.mouse.move(*to_px(page, canvas, *p), steps=2)
    page.mouse.up()


def errors(page):
    return [m for m in page.console if m[0] in ("error", "pageerror")]


def test_draw_a_demo_run_and_watch_it_reach_the_goal(page, stack, tmp_path):
    draw(page, ROUTE_T1)
    expect(page.locator("#demo-info")).to_contain_text("drawn")
    n_points = int(re.search(r"(\d+) points", page.inner_text("#demo-info")).group(1))
    assert n_points >= 2 * 12
    page.click("#mask")
    expect(page.locator("#mask-info")).to_contain_text("tokens feasible")
    n_feasible = int(re.search(r"mask: (\d+) of", page.inner_text("#mask-info")).group(1))
    assert page.get_attribute("#mask-info", "data-paths") == str(n_feasible) and n_feasible > 0
    page.select_option("#speed", "10")
    page.click("#run")
    status = page.locator("#status")
    # mid-episode: pause, look (the screenshot), resume at full speed
    expect(status).to_have_attribute("data-decisions", re.compile(r"^([6-9]|\d\d+)$"), timeout=60000)
    page.click("#pause")
    time.sleep(0.3)
    assert page.locator("#pause").inner_text() == "resume"
    shot = tmp_path / "studio.png"
    page.screenshot(path=str(shot), clip={"x": 0, "y": 0, "width": 940, "height": 640})
    assert shot.stat().st_size > 10_000
    if os.environ.get("MSTT_STUDIO_SCREENSHOT"):
        shutil.copy(shot, os.environ["MSTT_STUDIO_SCREENSHOT"])
    page.select_option("#speed", "0")
    page.click("#pause")
    expect(status).to_contain_text("goal reached", timeout=60000)
    # every decision of the episode was streamed to the page, and the episode had as many as it should
    info = stack["info"]
    expected = math.ceil(info["spec"]["episode_len"] / info["replan_every"])
    assert status.get_attribute("data-decisions") == status.get_attribute("data-decisions-end") == str(expected)
    assert page.inner_text("#ro-dec-0") == f"{expected} of {expected}"
    assert float(status.get_attribute("data-first-decision-ms")) > 0
    assert errors(page) == []


def test_bad_inputs_get_a_visible_error_and_the_studio_keeps_serving(page, stack, tmp_path):
    status = page.locator("#status")
    # a one-point demo (a click, no drag)
    page.mouse.click(*to_px(page, "#map", 2.0, 1.0))
    expect(status).to_contain_text("error")
    expect(status).to_contain_text("at least 2 points")
    # a stroke that leaves the map (into the outer wall)
    draw(page, [(1.0, 1.0), (1.0, 4.0), (6.3, 5.3)])
    expect(status).to_contain_text("outside the map")
    # a 50 MB file
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:                           # sparse: 50 MB on the page, nothing on the disk
        f.truncate(50_000_000)
    page.set_input_files("#demo-file", str(big))
    expect(status).to_contain_text("error")
    expect(status).to_contain_text("MiB")
    # a file that is not a demo
    page.set_input_files("#demo-file", files=[{"name": "bad.csv", "mimeType": "text/csv", "buffer": b"1,1\nfoo\n"}])
    expect(status).to_contain_text("bad.csv")
    # a malformed websocket message and an oversized one, from outside the page
    from websockets.sync.client import connect

    ws_url = stack["url"].replace("http://", "ws://") + "ws"
    with connect(ws_url) as ws:
        assert '"hello"' in ws.recv(timeout=10)
        ws.send("{not json")
        assert "must be JSON" in ws.recv(timeout=10)
        ws.send('{"type": "select", "world": 42}')
        assert "unknown world" in ws.recv(timeout=10)
    with connect(ws_url, max_size=None) as ws:
        ws.recv(timeout=10)
        ws.send("x" * (50 << 20))
        with pytest.raises(Exception):
            for _ in range(5):
                ws.recv(timeout=10)
        assert ws.close_code == 1009
    # the studio still serves: the page draws a demo and runs it to the goal
    draw(page, ROUTE_T1)
    expect(page.locator("#demo-info")).to_contain_text("drawn")
    page.select_option("#speed", "0")
    page.click("#run")
    expect(status).to_contain_text("goal reached", timeout=60000)
    assert urllib.request.urlopen(stack["url"] + "health", timeout=5).read() == b"ok"
    assert errors(page) == []


def test_a_goal_clicked_on_the_map_is_the_episodes(page):
    """The shipped planner takes a goal: the goal tool is on, a click moves the goal, and the episode
    (the demo drawn on to the far corner) counts its arrival at the clicked goal."""
    expect(page.locator("#goal-info")).to_have_attribute("data-takes-goal", "true")
    assert not page.locator('#tool option[value="goal"]').is_disabled()
    draw(page, ROUTE_T1)
    expect(page.locator("#demo-info")).to_contain_text("drawn")
    page.select_option("#tool", "goal")
    page.mouse.click(*to_px(page, "#map", 1.0, 4.0))
    # (1, 4) to a pixel's rounding
    expect(page.locator("#goal-info")).to_contain_text(re.compile(r"goal: (0\.9\d|1\.0\d), (3\.9\d|4\.0\d)"))
    page.select_option("#speed", "0")
    page.click("#run")
    expect(page.locator("#status")).to_contain_text("goal reached", timeout=60000)


def test_a_planner_that_dies_mid_episode_shows_an_error_and_the_next_run_fails_over(page, stack):
    status = page.locator("#status")
    draw(page, ROUTE_T1)
    expect(page.locator("#demo-info")).to_contain_text("drawn")
    page.select_option("#speed", "5")
    page.click("#run")
    expect(status).not_to_have_attribute("data-decisions", "0", timeout=30000)
    page.click("#pause")
    stop(stack["planner"], kill=True)                    # the planner dies mid-episode
    page.click("#pause")                                 # resume: the next decision finds no planner
    expect(status).to_have_attribute("data-state", "error", timeout=60000)
    expect(status).to_contain_text("error")
    stack["planner"] = start_planner(stack["endpoint"], stack["tmp"] / "planner.log")
    wait_planner(stack["endpoint"])
    page.select_option("#speed", "0")
    page.click("#run")
    expect(status).to_contain_text("goal reached", timeout=60000)


def test_a_world_with_two_views_is_drawn_in_both(page):
    """FetchReach: a top view and a side view from its geometry; a stroke in each sets its own axes.
    (This service serves Maze2D only: the page says so, and drawing still works.)"""
    page.select_option("#world", "fetch")
    expect(page.locator("#map-side")).to_have_attribute("data-axes", "0,2", timeout=30000)
    assert page.get_attribute("#map", "data-axes") == "0,1"
    expect(page.locator("#status")).to_contain_text("error", timeout=30000)     # no fetch planner here
    top = [(1.5, 0.45), (1.2, 0.6), (1.1, 1.1)]
    draw(page, top, canvas="#map")
    info = page.locator("#demo-info")
    expect(info).to_contain_text("drawn")
    after_top = info.inner_text()
    side = [(1.5, 0.45), (1.2, 0.5), (1.1, 0.6)]
    draw(page, side, canvas="#map-side", per_leg=6)          # fewer points: the side stroke's demo replaces it
    expect(info).not_to_have_text(after_top)
    expect(info).to_contain_text("drawn")
    assert errors(page) == []
