"""The studio without a browser: world geometry as data, the runner's decision hook, drawing from
the geometry, and the studio's session logic (demos, bad inputs, runs streamed decision by decision)
with a stand-in planner. The page in a real browser: tests/test_studio_browser.py."""
from __future__ import annotations

import base64
import json
import time

import numpy as np
import pytest

from sim_client.worlds import get_world, world_names

ROLES = {"wall", "blocked", "forbidden", "table", "workspace", "room", "door", "box"}


# ----------------------------------------------------------------------------------- geometry

@pytest.mark.parametrize("env", world_names())
def test_geometry_is_plain_data_in_the_schema(env):
    world = get_world(env)
    if world.geometry is None:                  # optional: a plug-in world may have none (not drawn)
        pytest.skip(f"{env} has no geometry")
    for variant in ("Source",) + world.targets:
        g = world.geometry(variant)
        assert json.loads(json.dumps(g)) == g                   # JSON-able as it is
        dims = len(g["dims"])
        assert g["position"]["from"] in ("state", "info") and g["demo"] in ("positions", "path")
        assert len(g["start"]) == dims and len(g["goal"]) == dims and g["goal_radius"] > 0
        assert len(g["draw_low"]) == dims and np.all(np.less(g["draw_low"], g["draw_high"]))
        for v in g["views"]:
            x0, y0, x1, y1 = v["bounds"]
            assert x0 < x1 and y0 < y1 and len(v["axes"]) == 2 and max(v["axes"]) < dims
        for s in g["shapes"]:
            assert s["kind"] == "box" and s["role"] in ROLES
            assert len(s["low"]) == dims and np.all(np.less(s["low"], s["high"]))
        if g["demo"] == "path":
            assert world.demo_from_path is not None


def test_maze_geometry_is_the_maze_map():
    from sim_client.worlds.maze2d.env import free_cells, maze_map

    g = get_world("maze2d").geometry("T2")
    walls = {tuple(np.add(s["low"], 0.5).astype(int)) for s in g["shapes"] if s["role"] == "wall"}
    blocked = {tuple(np.add(s["low"], 0.5).astype(int)) for s in g["shapes"] if s["role"] == "blocked"}
    m = maze_map("T2")
    rows = len(m)
    for r, row in enumerate(m):
        for c, v in enumerate(row):
            cell = (c, rows - 1 - r)
            assert (cell in walls or cell in blocked) == bool(v)
    assert blocked and not blocked & set(free_cells("T2"))
    assert g["goal"] == list(get_world("maze2d").spec.goal)


def test_fetch_geometry_has_the_box_and_the_model_table():
    from sim_client.worlds.fetch.env import BOX_HIGH, BOX_LOW

    src, tgt = get_world("fetch").geometry("Source"), get_world("fetch").geometry("Target")
    box = [s for s in tgt["shapes"] if s["role"] == "forbidden"]
    assert len(box) == 1 and np.allclose(box[0]["low"], BOX_LOW) and np.allclose(box[0]["high"], BOX_HIGH)
    assert not [s for s in src["shapes"] if s["role"] == "forbidden"]
    table = [s for s in tgt["shapes"] if s["role"] == "table"]
    assert len(table) == 1 and table[0]["high"][2] <= BOX_LOW[2]      # read from FetchReach's model, under the box
    assert [v["axes"] for v in tgt["views"]] == [[0, 1], [0, 2]]


def test_visualnav_geometry_blocks_the_door_in_the_target():
    from sim_client.worlds.visualnav import layout as L

    g = get_world("visualnav").geometry("Target")
    blocked = [s for s in g["shapes"] if s["role"] == "blocked"]
    assert len(blocked) == len(L.BLOCKERS["Target"]) == 1
    assert not [s for s in get_world("visualnav").geometry("Source")["shapes"] if s["role"] == "blocked"]
    assert len([s for s in g["shapes"] if s["role"] == "room"]) == len(L.ROOMS)


# ----------------------------------------------------------------------------------- the runner's hook

class LinePlanner:
    """Plans a straight option toward a point (enough to move the ball; no torch)."""

    def __init__(self, env="maze2d"):
        self.spec = get_world(env).spec

    def plan(self, state, seed):
        H = self.spec.horizon
        act = np.tile(np.array([0.0, 1.0], np.float32), (H, 1))
        obs = np.repeat(np.asarray(state, np.float32)[None], H, 0)
        obs[:, 1] += np.arange(1, H + 1) * 0.02
        return {"observations": obs, "actions": act, "token": 3, "q": 0.5, "n_feasible": 7, "fallback": None,
                "diagnostics": {"n_sampled": 10}}


def test_on_decision_streams_every_step_once():
    from sim_client.runner import run_episode

    events = []
    rec = run_episode("maze2d", "T1", LinePlanner().plan, seed=0, replan_every=16, on_decision=events.append)
    assert len(events) == len(rec["tokens"]) == int(np.ceil(get_world("maze2d").spec.episode_len / 16))
    assert [e["k"] for e in events] == list(range(len(events)))
    trail = np.concatenate([np.asarray(events[0]["states"])] + [np.asarray(e["states"])[1:] for e in events[1:]])
    assert np.array_equal(trail.astype(np.float32), rec["states"])
    assert events[-1]["done"] and not any(e["done"] for e in events[:-1])
    assert events[-1]["return"] == rec["return"]


def test_on_decision_may_stop_the_episode():
    from sim_client.runner import make_world, run_episode

    class Stop(Exception):
        pass

    def stop(ev):
        if ev["k"] == 1:
            raise Stop()

    world = make_world("maze2d", "T1")
    with pytest.raises(Stop):
        run_episode("maze2d", "T1", LinePlanner().plan, seed=0, replan_every=16, on_decision=stop, world=world)
    obs, _ = world.reset(seed=1)            # the world given is still usable (not closed by the runner)
    assert obs["observation"].shape == (4,)
    world.close()


# ----------------------------------------------------------------------------------- drawing

def test_scene_draws_every_view_with_overlays():
    from sim_client.scene import STYLE, ViewRenderer, positions, side_by_side

    g = get_world("fetch").geometry("Target")
    views = [ViewRenderer(g, i, width=200) for i in range(len(g["views"]))]
    states = np.zeros((5, 10))
    states[:, :3] = np.linspace(g["start"], g["goal"], 5)
    trail = positions(g, states)
    assert trail.shape == (5, 3)
    imgs = [v.frame(demo=trail, trail=trail, option=trail[:3], candidates=[(trail, True), (trail[::-1], False)])
            for v in views]
    pic = np.asarray(side_by_side(imgs).convert("RGB"))
    red = tuple(int(STYLE["roles"]["forbidden"]["fill"][i:i + 2], 16) for i in (1, 3, 5))
    assert pic.shape[1] == sum(i.size[0] for i in imgs) + 4
    # the forbidden box's colour shows up (blended over the background), the trail's too
    assert (np.abs(pic.astype(int) - red).sum(-1) < 120).any()
    blue = tuple(int(STYLE["trail"][i:i + 2], 16) for i in (1, 3, 5))
    assert (np.abs(pic.astype(int) - blue).sum(-1) < 30).any()


def test_positions_from_info_when_the_state_is_a_frame():
    from sim_client.scene import positions

    g = get_world("visualnav").geometry("Target")
    pos = np.array([[1.0, 2.0], [1.5, 2.5]])
    assert np.array_equal(positions(g, np.zeros((2, 12288), np.uint8), {"pos": pos}), pos)
    assert positions(g, np.zeros((2, 12288), np.uint8)) is None


# ----------------------------------------------------------------------------------- the session

class FakeClient:
    """The studio's planner surface (``info``, ``mask``, ``plan_fn``) over the tests' FakePlanner."""

    def __init__(self, env="maze2d", takes_goal=False):
        from tests.fakes import FakePlanner

        self.p = FakePlanner(env)
        self.takes_goal = takes_goal
        self.closed = False
        self.goals = []

    def info(self):
        return {"method": "fake", "needs_mask": True, "codebook_size": self.p.codebook_size, "replan_every": 16,
                "execution": "open_loop", "takes_goal": self.takes_goal}

    def mask(self, demo):
        ctx = self.p.encode_demo(demo)
        return ctx, ctx.n_feasible

    def token_paths(self, demo):
        return None

    def plan_fn(self, handle, candidates=False, goal=None):
        assert candidates                     # the studio asks for them where the map can draw them
        self.goals.append(goal)

        def fn(state, seed):
            out = self.p.plan(state, handle, seed=seed)
            obs = np.repeat(out["observations"][None], 5, 0)
            out["candidates"] = {"observations": obs, "feasible": np.array([True, False, True, False, True]),
                                 "q": np.arange(5.0), "tokens": np.arange(5)}
            return out
        return fn

    def close(self):
        self.closed = True


@pytest.fixture
def session():
    from sim_client.studio.core import PlannerEntry, Planners, Session, Studio

    studio = Studio(Planners([PlannerEntry("fake", "maze2d", "fake planner", FakeClient)]))
    out = []
    s = Session(studio, out.append)
    s.handle({"type": "select", "world": "maze2d", "target": "T1"})
    yield s, out
    s.close()


def _last(out, kind):
    return [m for m in out if m["type"] == kind][-1]


def test_session_streams_a_run_decision_by_decision(session):
    s, out = session
    assert _last(out, "world")["geometry"]["views"][0]["name"] == "top"
    s.handle({"type": "pick_demo", "name": "suite:T1-corners"})
    assert _last(out, "demo")["n_points"] == 3
    s.handle({"type": "mask", "planner": "fake"})
    assert _last(out, "mask")["n_feasible"] > 0
    s.handle({"type": "run", "planner": "fake", "seed": 3, "speed": 0})
    for done in s.runs:
        assert done.wait(60)
    end = _last(out, "end")
    decisions = [m for m in out if m["type"] == "decision"]
    assert len(decisions) == end["decisions"] == int(np.ceil(get_world("maze2d").spec.episode_len / 16))
    assert [d["k"] for d in decisions] == list(range(len(decisions)))
    assert sum(len(d["trail"]) - 1 for d in decisions) == get_world("maze2d").spec.episode_len
    c = decisions[0]["candidates"]
    assert len(c["paths"]) == 5 and c["feasible"] == [True, False, True, False, True] and c["q"][4] == 4.0
    assert json.loads(json.dumps(out)) == out               # every message is plain JSON


def test_session_refuses_bad_input_with_one_line(session):
    from sim_client.studio.core import StudioError

    s, out = session
    bad = [({"type": "set_demo", "points": [[1.0, 1.0]]}, "at least 2 points"),
           ({"type": "set_demo", "points": [[1.0, 1.0], [6.3, 5.3]]}, "outside the map"),
           ({"type": "set_demo", "points": [[1.0, 1.0], [1.0, 1.0]]}, "length"),
           ({"type": "set_demo", "points": "abc"}, "list"),
           ({"type": "set_demo", "points": [[1, 2, 3], [4, 5, 6]]}, "2 coordinates"),
           ({"type": "upload", "name": "d.csv", "data": base64.b64encode(b"1,2\nx,y\n").decode()}, "d.csv: line 2"),
           ({"type": "upload", "name": "d.exe", "data": ""}, "a demo file is"),
           ({"type": "upload", "name": "d.csv", "data": "###"}, "not base64"),
           ({"type": "upload", "name": "d.csv", "data": "A" * (12 << 20)}, "larger than"),
           ({"type": "upload", "name": "r.mpk", "data": base64.b64encode(b"\x01\x02").decode()}, "not a message"),
           ({"type": "run", "planner": "fake"}, "demo first"),
           ({"type": "run", "planner": "nope"}, "unknown planner"),
           ({"type": "run", "planner": "fake", "seed": -1}, "seed"),
           ({"type": "run", "planner": "fake", "speed": "fast"}, "speed"),
           ({"type": "select", "world": "nowhere"}, "unknown world"),
           ({"type": "pick_demo", "name": "suite:nope"}, "unknown demo"),
           ({"type": "bogus"}, "unknown message type"),
           ([1, 2], "JSON object"),
           ({"type": "replays"}, "no --replay-dir")]
    for msg, words in bad:
        with pytest.raises(StudioError, match=words):
            s.handle(msg)
    # and it keeps working
    s.handle({"type": "upload", "name": "ok.csv", "data": base64.b64encode(b"1,1\n1,2.5\n1,4\n").decode()})
    assert _last(out, "demo")["n_points"] == 3 and _last(out, "demo")["source"] == "file ok.csv"


def test_a_goal_goes_only_to_a_planner_that_takes_one(session):
    s, out = session
    s.handle({"type": "pick_demo", "name": "suite:T1-corners"})
    from sim_client.studio.core import StudioError

    with pytest.raises(StudioError, match="fixed goal"):
        s.handle({"type": "run", "planner": "fake", "seed": 0, "speed": 0, "goal": [2.0, 4.0]})
    s.handle({"type": "info", "planner": "fake"})
    assert _last(out, "planner")["takes_goal"] is False


def test_a_clicked_goal_reaches_a_planner_that_takes_one():
    from sim_client.studio.core import PlannerEntry, Planners, Session, Studio, StudioError

    client = FakeClient(takes_goal=True)
    studio = Studio(Planners([PlannerEntry("fake", "maze2d", "fake planner", lambda: client)]))
    out = []
    s = Session(studio, out.append)
    try:
        s.handle({"type": "select", "world": "maze2d", "target": "T1"})
        s.handle({"type": "pick_demo", "name": "suite:T1-corners"})
        with pytest.raises(StudioError, match="outside the map"):
            s.handle({"type": "run", "planner": "fake", "seed": 0, "speed": 0, "goal": [9.0, 4.0]})
        s.handle({"type": "run", "planner": "fake", "seed": 0, "speed": 0, "goal": [2.0, 4.0]})
        for done in s.runs:
            assert done.wait(60)
        assert np.allclose(client.goals[-1], [2.0, 4.0]) and _last(out, "end")["decisions"] > 0
        assert _last(out, "start")["goal"] == [2.0, 4.0]          # the episode's own goal, not the world's
    finally:
        s.close()


def test_pause_step_and_stop(session):
    s, out = session
    s.handle({"type": "pick_demo", "name": "suite:T1-corners"})
    s.handle({"type": "run", "planner": "fake", "seed": 0, "speed": 0})
    s.handle({"type": "control", "action": "pause"})
    count = lambda: len([m for m in out if m["type"] == "decision"])      # noqa: E731
    deadline = time.monotonic() + 30
    while count() < 1 and time.monotonic() < deadline:      # a decision on its way is still shown
        time.sleep(0.02)
    time.sleep(0.3)
    n = count()
    time.sleep(0.3)
    assert n >= 1 and count() == n                          # paused: nothing more
    s.handle({"type": "control", "action": "step"})
    while count() < n + 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)
    assert count() == n + 1                                 # one step: one decision
    s.handle({"type": "control", "action": "stop"})
    assert _last(out, "stopped")["lane"] == 0
    assert not [m for m in out if m["type"] == "end"]


def test_replay_of_a_recorded_trajectory(session, tmp_path):
    from shared import codec
    from shared.protocol import traj_message

    s, out = session
    states = np.zeros((40, 4), np.float32)
    states[:, 0] = 1.0
    states[:, 1] = np.linspace(1.0, 3.0, 40)
    msg = traj_message(env="maze2d", run="r1", episode="T1-0000", demo_id="d-1",
                       arrays={"states": states, "actions": np.zeros((39, 2), np.float32),
                               "rewards": np.zeros(39, np.float32)}, meta={"target": "T1"})
    s.handle({"type": "upload", "name": "T1-0000.mpk", "data": base64.b64encode(codec.encode(msg)).decode()})
    for done in s.runs:
        assert done.wait(30)
    decisions = [m for m in out if m["type"] == "decision"]
    trail = [decisions[0]["trail"][0]] + [p for d in decisions for p in d["trail"][1:]]
    assert np.allclose(trail, states[:, :2], atol=1e-4) and _last(out, "end")["replay"]


# ----------------------------------------------------------------------------------- video

def test_episode_video_draws_trail_option_and_candidates(tmp_path):
    from PIL import Image

    from sim_client.runner import run_episode
    from sim_client.scene import STYLE
    from sim_client.video import write_episode_gif

    line = LinePlanner()

    def plan(state, seed):
        out = line.plan(state, seed)
        out["candidates"] = {"observations": np.stack([out["observations"], out["observations"][::-1]]),
                             "feasible": np.array([True, False])}
        return out

    rec = run_episode("maze2d", "T1", plan, seed=0, replan_every=16)
    assert len(rec["candidates"]) == len(rec["tokens"])
    out = write_episode_gif("maze2d", "T1", rec, tmp_path / "ep.gif", demo=np.array([[1.0, 1.0], [1.0, 4.0]]),
                            max_frames=30)
    gif = Image.open(out)
    assert 10 <= gif.n_frames <= 30          # (Pillow merges identical frames)
    gif.seek(8)
    pic = np.asarray(gif.convert("RGB")).astype(int)
    for colour in (STYLE["trail"], STYLE["option"]):
        rgb = [int(colour[i:i + 2], 16) for i in (1, 3, 5)]
        assert (np.abs(pic - rgb).sum(-1) < 40).any(), colour


# ----------------------------------------------------------------------------------- candidates on the wire

@pytest.fixture(scope="module")
def maze_planner():
    from planner_server.methods import embedded_artifacts, load_planner

    return load_planner(next(p for p in embedded_artifacts() if p.name == "maze2d"))


def test_candidates_and_token_paths_over_the_service(maze_planner, serve):
    from sim_client.demos import builtin_demo
    from sim_client.planner_client import PlannerClient

    ep, prefix = serve([maze_planner])
    with PlannerClient("maze2d", [ep], prefix=prefix, wait_s=20) as pc:
        mask_id, _ = pc.infer_mask(builtin_demo("maze2d", "T1"))
        state = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
        plain = pc.plan(state, mask_id=mask_id, seed=2)
        full = pc.plan(state, mask_id=mask_id, seed=2, candidates=True)
        reply = pc.mask_reply(builtin_demo("maze2d", "T1"), paths=True)
        plain_mask = pc.mask_reply(builtin_demo("maze2d", "T1"))
    assert "candidates" not in plain
    np.testing.assert_array_equal(plain["observations"], full["observations"])
    c = full["candidates"]
    assert c["observations"].shape[1:] == (32, 4) and len(c["tokens"]) == len(c["feasible"]) == len(c["observations"])
    assert reply["paths"].shape == (reply["n_feasible"], 32, 2) and "paths" not in plain_mask


def goal_planner():
    """The tests' FakePlanner, saying it takes a goal and recording the goals it was given."""
    import dataclasses

    from tests.fakes import FakePlanner

    class GoalPlanner(FakePlanner):
        goals: list = []

        def info(self):
            return dataclasses.replace(super().info(), takes_goal=True)

        def plan_batch(self, states, contexts, seeds=None, n_candidates=None, goals=None, candidates=False):
            self.goals.append(goals)
            return super().plan_batch(states, contexts, seeds=seeds, n_candidates=n_candidates)

    return GoalPlanner("maze2d", version="goal-1")


def test_a_goal_travels_in_plan_requests_to_a_planner_that_takes_one(maze_planner, serve):
    from shared.protocol import ProtocolError
    from sim_client.planner_client import PlannerClient
    from tests.fakes import FakePlanner, demo_for

    gp = goal_planner()
    gp.goals = []
    ep, prefix = serve([gp])
    with PlannerClient("maze2d", [ep], prefix=prefix, wait_s=20) as pc:
        mask_id, _ = pc.infer_mask(demo_for(gp.spec))
        pc.plan(np.array([1.0, 1.0, 0.0, 0.0]), mask_id=mask_id, seed=0, goal=[2.0, 4.0])
        pc.plan(np.array([1.0, 1.0, 0.0, 0.0]), mask_id=mask_id, seed=0)
        with pytest.raises(ProtocolError, match="goal"):
            pc.plan(np.array([1.0, 1.0, 0.0, 0.0]), mask_id=mask_id, seed=0, goal=[2.0, 4.0, 1.0])
    assert np.allclose(gp.goals[0][0], [2.0, 4.0]) and gp.goals[1] is None
    assert maze_planner.info().takes_goal                                 # the shipped MSTT takes one
    fixed = FakePlanner("maze2d")                                          # a planner of the world's goal: refused
    ep2, prefix2 = serve([fixed], key_prefix=prefix + "m")
    with PlannerClient("maze2d", [ep2], prefix=prefix2, wait_s=20) as pc:
        mask_id, _ = pc.infer_mask(demo_for(gp.spec))
        with pytest.raises(ProtocolError, match="fixed goal"):
            pc.plan(np.array([1.0, 1.0, 0.0, 0.0]), mask_id=mask_id, seed=0, goal=[2.0, 4.0])


def test_token_paths_are_the_admitted_codes_in_world_coordinates(maze_planner):
    from sim_client.demos import builtin_demo
    from tests.fakes import FakePlanner

    ctx = maze_planner.encode_demo(builtin_demo("maze2d", "T1"))
    paths = maze_planner.token_paths(ctx)
    assert paths.shape == (ctx.n_feasible, 32, 2)
    assert FakePlanner("maze2d").token_paths(ctx) is None          # the contract's default: nothing to draw
    lo, hi = np.asarray(maze_planner.spec.bounds_low), np.asarray(maze_planner.spec.bounds_high)
    inside = ((paths >= lo - 0.5) & (paths <= hi + 0.5)).all(-1).mean()
    assert inside > 0.95                  # decoded codes lie in the maze (absolute positions)


def test_compare_runs_two_planners_on_the_same_demo_and_seed():
    from sim_client.studio.core import PlannerEntry, Planners, Session, Studio

    studio = Studio(Planners([PlannerEntry("a", "maze2d", "planner a", FakeClient),
                              PlannerEntry("b", "maze2d", "planner b", FakeClient)]))
    out = []
    s = Session(studio, out.append)
    try:
        s.handle({"type": "select", "world": "maze2d", "target": "T2"})
        s.handle({"type": "pick_demo", "name": "suite:T2-corners"})
        s.handle({"type": "run", "planner": "a", "compare": "b", "seed": 4, "speed": 0})
        for done in s.runs:
            assert done.wait(60)
        ends = {m["lane"]: m for m in out if m["type"] == "end"}
        starts = {m["lane"]: m for m in out if m["type"] == "start"}
        assert set(ends) == {0, 1} and starts[0]["planner"] == "a" and starts[1]["planner"] == "b"
        assert starts[0]["seed"] == starts[1]["seed"] == 4
        lanes = [[m for m in out if m["type"] == "decision" and m["lane"] == i] for i in (0, 1)]
        assert [len(x) for x in lanes] == [ends[0]["decisions"], ends[1]["decisions"]]
        # the same stand-in planner, demo and seed: the same episode in both lanes
        assert [d["trail"] for d in lanes[0]] == [d["trail"] for d in lanes[1]]
    finally:
        s.close()


@pytest.mark.slow          # a process's first VisualNav world: MiniWorld's texture loading (docs/studio.md)
def test_a_path_drawn_on_an_image_world_becomes_its_frames():
    from sim_client.studio.core import PlannerEntry, Planners, Session, Studio
    from sim_client.worlds.visualnav import layout as L

    studio = Studio(Planners([PlannerEntry("fake", "visualnav", "fake", lambda: None)]))
    out = []
    s = Session(studio, out.append)
    try:
        s.handle({"type": "select", "world": "visualnav", "target": "Target"})
        assert _last(out, "world")["frame_shape"] == [64, 64, 3]
        path = [list(L.START), [2.0, 2.0], [2.0, 4.5]]            # from the start into the A-B doorway
        s.handle({"type": "set_demo", "points": path})
        demo = _last(out, "demo")
        assert demo["source"] == "drawn" and demo["n_points"] > 5 and len(demo["frames"]) == 8
        assert demo["frames"][0].startswith("data:image/png;base64,")
        seen = np.asarray(demo["points"])
        assert np.linalg.norm(seen[0] - path[0]) < 0.05 and np.linalg.norm(seen[-1] - path[-1]) < 0.5
        assert s.demo.shape == (demo["n_points"], 64, 64, 3) and s.demo.dtype == np.uint8
    finally:
        s.close()


# ----------------------------------------------------------------------------------- safety

def test_the_studio_checks_its_token_and_the_origin(tmp_path):
    import subprocess
    import sys
    import urllib.error
    import urllib.request
    from pathlib import Path

    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from shared.zenoh_config import free_port

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-m", "sim_client.cli", "studio", "--host", "0.0.0.0"], cwd=root,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "needs" not in r.stdout and "--token" in r.stderr      # off loopback: no token, no studio
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "sim_client.cli", "studio", "--port", str(port), "--token", "s3cret",
                          "--connect", f"tcp/127.0.0.1:{free_port()}", "--wait", "0.5", "--quiet"], cwd=root,
                         stdout=open(tmp_path / "studio.log", "wb"), stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(url + "health", timeout=2)
                break
            except OSError:
                assert p.poll() is None and time.monotonic() < deadline, (tmp_path / "studio.log").read_text()
                time.sleep(0.2)
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url, timeout=5)
        assert e.value.code == 403
        page = urllib.request.urlopen(url + "?token=s3cret", timeout=5)
        assert b"MSTT studio" in page.read() and "mstt_studio_token" in page.headers.get("set-cookie", "")
        ws = f"ws://127.0.0.1:{port}/ws"
        with pytest.raises(InvalidStatus):
            connect(ws, open_timeout=10)
        with pytest.raises(InvalidStatus):
            connect(ws + "?token=wrong", open_timeout=10)
        with pytest.raises(InvalidStatus):                     # another site's page, even with the token
            connect(ws + "?token=s3cret", origin="http://evil.example", open_timeout=10)
        with connect(ws + "?token=s3cret", origin=f"http://127.0.0.1:{port}", open_timeout=10) as c:
            assert json.loads(c.recv(timeout=10))["type"] == "hello"
    finally:
        p.terminate()
        p.wait(15)


def test_replays_come_from_the_recorders_folder_by_index(tmp_path):
    from shared import codec
    from shared.protocol import traj_message
    from sim_client.studio.core import PlannerEntry, Planners, Session, Studio, StudioError

    rec = tmp_path / "rec"
    states = np.stack([np.full(20, 1.0), np.linspace(1.0, 2.0, 20), np.zeros(20), np.zeros(20)], 1).astype(np.float32)
    msg = traj_message(env="maze2d", run="r1", episode="T1-0000", demo_id="d-1",
                       arrays={"states": states, "actions": np.zeros((19, 2), np.float32),
                               "rewards": np.zeros(19, np.float32)})
    f = rec / "maze2d" / "r1" / "traj" / "T1-0000.mpk"
    f.parent.mkdir(parents=True)
    f.write_bytes(codec.encode(msg))
    rows = [{"env": "maze2d", "run": "r1", "kind": "traj", "name": "T1-0000", "episode": "T1-0000",
             "file": "maze2d/r1/traj/T1-0000.mpk", "n_steps": 20},
            {"env": "maze2d", "run": "r1", "kind": "traj", "name": "evil", "episode": "evil",
             "file": "../../etc/passwd", "n_steps": 1}]
    (rec / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    studio = Studio(Planners([PlannerEntry("fake", "maze2d", "fake", FakeClient)]), replay_dir=str(rec))
    out = []
    s = Session(studio, out.append)
    try:
        s.handle({"type": "select", "world": "maze2d", "target": "T1"})
        s.handle({"type": "replays"})
        runs = _last(out, "replays")["runs"]
        assert [r["episode"] for r in runs] == ["T1-0000", "evil"]
        with pytest.raises(StudioError, match="not in the replay folder"):
            s.handle({"type": "replay", "id": 1})                  # a path out of the folder is refused
        with pytest.raises(StudioError, match="unknown replay"):
            s.handle({"type": "replay", "id": "../x"})
        s.handle({"type": "replay", "id": 0})
        for done in s.runs:
            assert done.wait(30)
        assert _last(out, "end")["steps"] == 19 and _last(out, "start")["replay"]
    finally:
        s.close()


def test_only_the_server_module_imports_the_web_stack():
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys; import sim_client.cli as c; c.build_parser(); import sim_client.studio.core, sim_client.scene, "
            "sim_client.video; print(sorted(m for m in ('starlette', 'uvicorn', 'websockets') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "[]", r.stderr[-2000:]
