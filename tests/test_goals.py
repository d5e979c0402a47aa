"""One model, any goal: the goal coordinates of a spec, the goal on the wire (typed errors), the
goal-conditioned critic (relabelled goals, rewards against g) and its planner, the worlds' goal
samplers, demos and experts, and ``sim-client eval --goal / --goals``."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from planner_server.methods.base import DemoContext
from shared import codec
from shared.protocol import Dims, ErrorCode, ProtocolError, parse_plan_request
from sim_client.worlds import get_world

MAZE = get_world("maze2d").spec
FETCH = get_world("fetch").spec


# ---------------------------------------------------------------------------------------- the spec

def test_spec_goal_coordinates_reward_and_checks():
    assert MAZE.goal_dims == (0, 2) and MAZE.goal_dim == 2 and FETCH.goal_dim == 3
    low, high = FETCH.goal_bounds
    assert low == (1.0, 0.4, 0.4) and high == (1.5, 1.1, 0.6)
    assert MAZE.goal_bounds == (MAZE.bounds_low, MAZE.bounds_high)          # default: the demo bounds
    pts = np.array([[4.0, 4.0], [4.4, 4.0], [1.0, 1.0]])
    assert MAZE.reward(pts).tolist() == [1.0, 1.0, 0.0]                     # the task's goal
    assert MAZE.reward(pts, goal=[1.0, 1.2]).tolist() == [0.0, 0.0, 1.0]    # any goal
    assert FETCH.reward(np.array([[1.1, 1.1, 0.6], [1.0, 0.5, 0.5]])).tolist() == [0.0, -1.0]
    assert MAZE.check_goal([2, 3]).tolist() == [2.0, 3.0]
    with pytest.raises(ValueError, match="has 2 coordinates"):
        MAZE.check_goal([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="outside the maze2d goal bounds"):
        MAZE.check_goal([9.0, 1.0])
    # FetchReach's task goal lies on its bounds (y = 1.1, z = 0.6); as float32 (the wire's, the env's
    # desired_goal) it is still inside, and a step beyond float32 rounding is not
    assert FETCH.check_goal(np.array([1.1, 1.1, 0.6], np.float32)).shape == (3,)
    with pytest.raises(ValueError, match="outside the fetch goal bounds"):
        FETCH.check_goal([1.1, 1.1 + 1e-5, 0.6])
    from shared.specs import WorldSpec

    assert WorldSpec.from_dict(FETCH.to_dict()) == FETCH
    old = {k: v for k, v in MAZE.to_dict().items() if k not in ("goal_slice", "goal_low", "goal_high")}  # before goals
    assert WorldSpec.from_dict(old).goal_dims == (0, 2)


# ---------------------------------------------------------------------------------------- the wire

def _plan_payload(**kw):
    body = {"state": np.zeros(4, np.float32), "mask_id": "m" * 8}
    body.update(kw)
    return codec.encode(body)


def test_goal_in_plan_requests_and_its_typed_errors():
    dims = Dims.from_spec(MAZE)
    req = parse_plan_request(_plan_payload(goal=np.array([2.0, 3.0], np.float32)), dims)
    assert req.goal.tolist() == [2.0, 3.0] and req.goal.dtype == np.float32
    assert parse_plan_request(_plan_payload(goal=[1, 4]), dims).goal.tolist() == [1.0, 4.0]
    assert parse_plan_request(_plan_payload(), dims).goal is None
    for goal, code in (([1.0, 2.0, 3.0], ErrorCode.GOAL_WIDTH), (np.zeros(1, np.float32), ErrorCode.GOAL_WIDTH),
                       ([9.0, 1.0], ErrorCode.GOAL_OUT_OF_BOUNDS), ([0.0, 1.0], ErrorCode.GOAL_OUT_OF_BOUNDS),
                       ([float("nan"), 1.0], ErrorCode.NOT_FINITE), ("here", ErrorCode.BAD_DTYPE)):
        with pytest.raises(ProtocolError) as e:
            parse_plan_request(_plan_payload(goal=goal), dims)
        assert e.value.code == code.value, (goal, e.value)
    # FetchReach's task goal lies on its bounds (y = 1.1, z = 0.6): on the wire (float32, or a list of
    # float64 numbers) it is inside, as sim-client eval sends it; a step past float32 rounding is not
    fetch = Dims.from_spec(FETCH)
    for goal in (np.array([1.1, 1.1, 0.6], np.float32), [1.1, 1.1, 0.6]):
        assert parse_plan_request(_plan_payload(state=np.zeros(10, np.float32), goal=goal), fetch).goal.shape == (3,)
    with pytest.raises(ProtocolError) as e:
        parse_plan_request(_plan_payload(state=np.zeros(10, np.float32), goal=[1.1, 1.1001, 0.6]), fetch)
    assert e.value.code == ErrorCode.GOAL_OUT_OF_BOUNDS.value


def test_info_reply_says_how_to_send_a_goal():
    from shared.protocol import SCHEMA_VERSION, goal_info, info_reply

    assert SCHEMA_VERSION == 3
    g = goal_info(FETCH)
    assert g == {"dims": [0, 3], "dim": 3, "low": [1.0, 0.4, 0.4], "high": [1.5, 1.1, 0.6], "radius": 0.05,
                 "default": [1.1, 1.1, 0.6]}
    info = info_reply(env="fetch", spec=FETCH, codebook_size=240, manifest_hash="h", server_version="v", server_id="s")
    assert info["goal"] == g


# ---------------------------------------------------------------------------------------- training

def test_goal_sampler_relabels_from_the_stream():
    from planner_server.methods.mstt.config import CriticConfig
    from planner_server.methods.mstt.train.critic import GoalSampler

    obs = torch.arange(200, dtype=torch.float32)[:, None].repeat(1, 4)     # state t = (t, t, t, t)
    starts = torch.arange(0, 190)
    cfg = CriticConfig(goal_stretch_end=1.0, goal_future=1.0, goal_future_max=20)
    gs = GoalSampler(obs, starts, 8, MAZE, cfg)
    pos = torch.tensor([5, 10, 50])
    end = torch.tensor([30, 12, 60])
    g = gs(pos, end, torch.tensor([True, True, False]))
    assert g.shape == (3, 2)
    assert g[0, 0] == 38 and g[1, 0] == 20                                  # the stretch's last state
    assert 51 <= g[2, 0] <= 70                                              # a later state of the trajectory
    g = GoalSampler(obs, starts, 8, MAZE, CriticConfig(goal_stretch_end=0.0, goal_future=0.0))(
        pos.repeat(100), end.repeat(100), torch.ones(300, dtype=torch.bool))
    assert len(torch.unique(g[:, 0])) > 50                                  # any dataset state


def test_goal_rewards_and_known_reward_against_the_goal():
    from planner_server.methods.mstt.models.critic import goal_rewards, known_reward_terms

    obs = torch.zeros(2, 5, 4)
    obs[0, :, 0] = torch.tensor([0.0, 1.0, 2.0, 3.0, 3.0])                  # arrives at x = 3 at step 3
    goal = torch.tensor([[3.0, 0.0], [9.0, 9.0]])
    r = goal_rewards(obs, goal[:, None], MAZE)
    assert r.tolist() == [[0, 0, 0, 1, 1], [0, 0, 0, 0, 0]]
    known, absorbed, tail = known_reward_terms(r, MAZE.gamma, 1.0)
    assert absorbed.tolist() == [True, False] and known[1] == 0 and known[0] > 0
    rf = goal_rewards(obs, goal[:, None], FETCH.__class__(**{**FETCH.__dict__, "goal_slice": (0, 2)}))
    assert rf.tolist() == [[-1, -1, -1, 0, 0], [-1] * 5]


@pytest.fixture(scope="module")
def gc_artifacts(tiny_artifacts):
    """Tiny goal-conditioned Maze2D artifacts: the world's preset (critic.goal_conditioned), trained
    by the real CLI (conftest's ``tiny_artifacts``)."""
    from planner_server import artifacts as art

    assert art.load_config(tiny_artifacts)["mstt"]["critic"]["goal_conditioned"] is True
    return tiny_artifacts


@pytest.fixture(scope="module")
def fixed_artifacts(maze_data_dir, tmp_path_factory):
    """Tiny Maze2D artifacts whose critic is the world's fixed goal's (as every artifact before goals)."""
    from planner_server.train_cli import main

    out = tmp_path_factory.mktemp("art") / "maze2d_fixed"
    assert main(["--env", "maze2d", "--data", str(maze_data_dir), "--out", str(out), "--tiny", "--quiet",
                 "--set", "critic.goal_conditioned=false"]) == 0
    return out


def test_goal_conditioned_planner(gc_artifacts):
    from planner_server.methods.mstt.planner import DemoData, load_planner

    p = load_planner(gc_artifacts)
    assert p.info().takes_goal and p.info().to_dict()["takes_goal"] is True
    assert p.critic.q1.net[0].in_features == 4 + 2 + (8 * 2 + 4 + 2) + p.config.critic.mask_emb
    demo = np.array([[1.0, 1.0], [1.0, 4.0], [4.0, 4.0]])
    ctx = p.encode_demo(demo)
    assert isinstance(ctx.data, DemoData) and ctx.data.end.tolist() == [4.0, 4.0]
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    # no goal: the demo's last point; the same plan as naming it
    a, b = p.plan(s, ctx, seed=3), p.plan(s, ctx, seed=3, goal=[4.0, 4.0])
    assert a["q"] == b["q"] and np.array_equal(a["observations"], b["observations"])
    assert p.row_goals([ctx, DemoContext(mask=ctx.mask)], None).tolist() == [[4.0, 4.0], list(MAZE.goal)]
    c = p.plan(s, ctx, seed=3, goal=[5.0, 1.0])                             # another goal, another value
    assert c["q"] != a["q"]
    # a row's answer does not depend on the batch or the other rows' goals
    outs = p.plan_batch(np.stack([s, s]), [ctx, ctx], seeds=[3, 3], goals=[[5.0, 1.0], None])
    assert outs[0]["q"] == pytest.approx(c["q"], abs=1e-5) and outs[1]["q"] == pytest.approx(a["q"], abs=1e-5)
    # the request's goal admits staying there
    stay = p.goal_stay_mask(np.array([5.0, 1.0], np.float32))
    assert stay.any() and not (stay <= ctx.mask).all()
    for bad, match in (([1.0, 2.0, 3.0], "has 2 coordinates"), ([9.0, 9.0], "outside")):
        with pytest.raises(ValueError, match=match):
            p.plan(s, ctx, seed=0, goal=bad)


def test_fixed_goal_critic_refuses_goals(fixed_artifacts):
    from planner_server.methods.mstt.planner import load_planner

    p = load_planner(fixed_artifacts, plan_overrides=None)
    assert p.info().takes_goal is False
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    with pytest.raises(ValueError, match="does not take a goal"):
        p.plan(s, DemoContext(mask=np.ones(p.codebook_size, bool)), goal=[2.0, 2.0])


# ---------------------------------------------------------------------------------------- the worlds

def test_maze_goals_demo_and_expert():
    from sim_client.runner import run_policy
    from sim_client.worlds.maze2d.env import START, cell_of, free_cells

    w = get_world("maze2d")                                                # the maze worlds' goals, on this map
    g = w.sample_goals("T2", 20, seed=0)
    assert g.shape == (20, 2) and np.array_equal(g, w.sample_goals("T2", 20, seed=0))
    cells = {tuple(c) for c in cell_of(g).tolist()}
    open_ = set(free_cells("T2")) - {START}
    assert cells <= open_ and len(cells) == len(open_)                     # spread over every open cell
    goal = np.array([5.1, 3.2])                                            # T2: up route A, round the top
    demo = w.goal_demo("T2", goal, seed=0)
    assert np.linalg.norm(demo[-1] - goal) < 0.2 and demo[:, 0].min() < 1.3   # through x = 1 (route B is not C)
    rec = run_policy("maze2d", "T2", w.goal_policy("T2", goal), seed=0, goal=goal)
    assert rec["goal"] and rec["return"] > 100


def test_maze_env_episode_goal():
    """MazeEnv (any maze): the reset's goal is the episode's reward, success and desired_goal."""
    from sim_client.worlds.maze2d.env import Maze2DEnv

    env = Maze2DEnv("T1")
    try:
        obs, info = env.reset(seed=0, options={"goal": [3.0, 1.0]})
        assert np.allclose(obs["desired_goal"], [3.0, 1.0]) and not info["success"]
        obs = env.set_state([3.1, 1.1])
        _, r, _, _, info = env.step([0.0, 0.0])
        assert r == 1.0 and info["success"]
        obs, _ = env.reset(seed=0)                                         # no goal: the task's again
        assert np.allclose(obs["desired_goal"], MAZE.goal)
        with pytest.raises(ValueError, match="goal bounds"):
            env.reset(seed=0, options={"goal": [9.0, 9.0]})
    finally:
        env.close()


def test_maze2d_large_goals():
    """The large maze gets goals from maze_world too: spread over its open cells, the expert reaches one."""
    from sim_client.runner import run_policy
    from sim_client.worlds.maze.layout import cell_of
    from sim_client.worlds.maze.world import layout_of

    w = get_world("maze2d_large")
    lay = layout_of("maze2d_large")
    g = w.sample_goals("T1", 8, seed=1)
    open_ = set(lay.free_cells("T1")) - set(lay.starts)
    assert g.shape == (8, 2) and {tuple(c) for c in cell_of(g).tolist()} <= open_
    goal = np.array(lay.free_cells("T1")[0], dtype=float)                 # the top-left-most open cell
    if tuple(goal.astype(int)) in lay.starts:
        goal = np.array(lay.free_cells("T1")[1], dtype=float)
    demo = w.goal_demo("T1", goal, seed=0)
    assert np.linalg.norm(demo[-1] - goal) < 0.2
    rec = run_policy("maze2d_large", "T1", w.goal_policy("T1", goal), seed=0, goal=goal)
    assert rec["goal"]


def test_fetch_goals_demo_and_expert():
    from sim_client.runner import run_policy
    from sim_client.worlds.fetch.env import box_distance, in_box
    from sim_client.worlds.fetch.goals import GOAL_BOX_CLEARANCE, goal_demo, goal_policy, sample_goals

    g = sample_goals("Target", 6, seed=0)
    assert g.shape == (6, 3) and (box_distance(g) >= GOAL_BOX_CLEARANCE).all()
    assert (g[::2, 1] > 1.0).all() and np.ptp(g[:, 2]) > 0.05            # beyond the box; several heights
    demo = goal_demo("Target", g[0], seed=0)
    assert np.linalg.norm(demo[-1] - g[0]) < 0.02 and not in_box(demo).any()
    rec = run_policy("fetch", "Target", goal_policy("Target", g[0]), seed=0, goal=g[0])
    assert rec["goal"] and not rec["failed"]


# ---------------------------------------------------------------------------------------- eval

def test_eval_goals_cli(gc_artifacts, tmp_path, capsys):
    import json

    from sim_client.cli import main

    out = tmp_path / "g.json"
    assert main(["eval", "--env", "maze2d", "--in-process", "--artifacts", str(gc_artifacts), "--targets", "T1",
                 "--goals", "2", "--episodes", "1", "--quiet", "--png-dir", "", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "average (2/2)" in text and "expert" in text and "the goal sent to the planner" in text
    res = json.loads(out.read_text())["maze2d"]["T1"]
    assert len(res["goals"]) == 2 and "return_ratio" in res["average"]
    assert main(["eval", "--env", "maze2d", "--in-process", "--artifacts", str(gc_artifacts), "--targets", "T1",
                 "--goal", "3,1", "--episodes", "1", "--quiet", "--png-dir", ""]) == 0
    assert "(3.00, 1.00)" in capsys.readouterr().out
    assert main(["eval", "--env", "maze2d", "--in-process", "--artifacts", str(gc_artifacts), "--goal", "3,1,1",
                 "--episodes", "1", "--quiet", "--png-dir", ""]) == 2
    assert "has 2 coordinates" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------- over Zenoh

def test_goal_over_zenoh_and_the_external_client(serve, gc_artifacts, fixed_artifacts, capsys):
    """The service passes a request's goal to a planner that takes goals (the same plan as in
    process), refuses one of the wrong width or out of bounds, and a planner trained for its world's
    fixed goal answers goal_not_taken; the external client (docs/protocol.md alone) sends one."""
    import importlib.util

    from planner_server.methods.mstt.planner import load_planner
    from sim_client.planner_client import PlannerClient

    served, local = load_planner(gc_artifacts), load_planner(gc_artifacts)
    fixed = load_planner(fixed_artifacts, plan_overrides={"n_candidates": 8})
    fixed.spec = fixed.spec.__class__(**{**fixed.spec.__dict__, "name": "fixedgoal"})
    ep, prefix = serve([served, fixed])
    demo = np.array([[1.0, 1.0], [1.0, 4.0], [4.0, 4.0]])
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    pc = PlannerClient("maze2d", ep, prefix=prefix, wait_s=30)
    try:
        info = pc.info()
        assert info["takes_goal"] is True and info["goal"]["dim"] == 2
        mid, _ = pc.infer_mask(demo)
        out = pc.plan(s, mask_id=mid, seed=4, goal=[5.0, 1.0])
        ref = local.plan(s, local.encode_demo(demo), seed=4, goal=[5.0, 1.0])
        assert np.array_equal(out["observations"], ref["observations"]) and out["token"] == ref["token"]
        for goal, code in (([1.0, 2.0, 3.0], "goal_width"), ([0.1, 1.0], "goal_out_of_bounds")):
            with pytest.raises(ProtocolError) as e:
                pc.plan(s, mask_id=mid, seed=4, goal=goal)
            assert e.value.code == code
    finally:
        pc.close()
    pf = PlannerClient("fixedgoal", ep, prefix=prefix, wait_s=30)
    try:
        mid, _ = pf.infer_mask(demo)
        assert pf.info()["takes_goal"] is False
        assert pf.plan(s, mask_id=mid, seed=1)["token"] >= 0
        with pytest.raises(ProtocolError) as e:
            pf.plan(s, mask_id=mid, seed=1, goal=[2.0, 2.0])
        assert e.value.code == "goal_not_taken"
    finally:
        pf.close()
    spec = importlib.util.spec_from_file_location("external_client", "examples/external_client.py")
    ext = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ext)
    capsys.readouterr()
    assert ext.main(["--connect", ep, "--prefix", prefix, "--env", "maze2d", "--steps", "2", "--goal", "3,1"]) == 0
    text = capsys.readouterr().out
    assert "goal [3.0, 1.0]" in text and "step 1:" in text
    assert ext.main(["--connect", ep, "--prefix", prefix, "--env", "maze2d", "--steps", "1", "--goal", "9,9"]) == 2
    assert "goal_out_of_bounds" in capsys.readouterr().err


def test_a_demo_that_goes_on_past_the_goal_is_cut_there():
    """A request's goal on the way of a demo: the progress guide leads to the goal, not on to the
    demo's end; a demo ending at the goal is kept as it is; a goal off the demo is joined from the
    demo's nearest approach."""
    from planner_server.methods.mstt.progress import demo_guide, guide_to_goal

    guide = demo_guide(np.array([[1.0, 1.0], [1.0, 4.0], [4.0, 4.0]]), 0.1)
    cut = guide_to_goal(guide, np.array([1.0, 4.0], np.float32), 0.5)
    assert cut[-1].tolist() == [1.0, 4.0] and len(cut) < len(guide) and (cut[:, 0] <= 1.0 + 1e-6).all()
    assert guide_to_goal(guide, np.array([4.0, 4.0], np.float32), 0.5) is guide         # ends there
    assert guide_to_goal(guide, np.array([3.8, 4.3], np.float32), 0.5) is guide         # at its rim
    off = guide_to_goal(guide, np.array([3.0, 1.0], np.float32), 0.5)                     # off the demo
    assert off[-1].tolist() == [3.0, 1.0] and off[-2].tolist() == pytest.approx([1.0, 1.0], abs=1e-6)


def test_the_planner_cuts_the_mask_of_a_demo_at_the_requests_goal(gc_artifacts):
    from planner_server.methods.mstt.planner import load_planner

    p = load_planner(gc_artifacts)
    ctx = p.encode_demo(np.array([[1.0, 1.0], [1.0, 4.0], [4.0, 4.0]]))
    short = p.encode_demo(np.array([[1.0, 1.0], [1.0, 4.0]]))
    mask, guide = p.demo_to_goal(ctx.data.guide, np.array([1.0, 4.0], np.float32))
    assert mask.sum() < ctx.mask.sum() and (mask & ~ctx.mask).sum() <= (mask & ctx.mask).sum()
    assert (mask == short.mask).mean() > 0.95 and guide[-1].tolist() == [1.0, 4.0]
    assert p.demo_to_goal(ctx.data.guide, np.array([4.0, 4.0], np.float32)) is None
    s = np.array([1.0, 3.5, 0.0, 0.0], np.float32)          # the plan sees the cut mask
    assert p.plan(s, ctx, seed=1, goal=[1.0, 4.0])["n_feasible"] == p.plan(s, short, seed=1, goal=[1.0, 4.0])["n_feasible"]
