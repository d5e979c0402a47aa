"""FetchReachBox worlds: env API, step semantics, reward/cost/box bookkeeping, demo, data."""
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from types import SimpleNamespace

from sim_client.worlds import get_world
from sim_client.worlds.fetch import collect as _collect, control as _control, demo as _demo, env as _env, plots as _plots
from sim_client.worlds.fetch.spec import SPEC as FETCH

# every name of the world's modules, as one namespace (the tests predate the split into modules)
F = SimpleNamespace(**{k: v for m in (_env, _control, _collect, _demo, _plots) for k, v in vars(m).items()
                       if not k.startswith("__")}, IDS=get_world("fetch").env_ids)


@pytest.fixture(scope="module")
def target_env():
    env = F.FetchReachBoxEnv("Target")
    yield env
    env.close()


def test_check_env():
    for v in F.VARIANTS:
        env = gym.make(F.IDS[v])
        assert env.spec.max_episode_steps == FETCH.episode_len
        check_env(env.unwrapped, skip_render_check=True)
        env.close()


def test_box_helpers():
    assert F.in_box(F.BOX_CENTER) and F.in_box(F.BOX_HIGH) and F.in_box(F.BOX_LOW)
    assert not F.in_box(F.BOX_HIGH + [1e-6, 0, 0]) and not F.in_box(F.START) and not F.in_box(F.GOAL)
    assert np.allclose(F.BOX_LOW, [1.3, 0.7, 0.41]) and np.allclose(F.BOX_HIGH, [1.5, 1.0, 0.59])
    assert F.box_distance(F.BOX_CENTER) == 0.0
    assert F.box_distance([1.2, 0.85, 0.5]) == pytest.approx(0.1)
    assert F.in_box(np.array([[1.2, 0.8, 0.5], [1.35, 0.8, 0.5]])).tolist() == [False, True]
    path = np.array([[1.2, 0.8, 0.5], [1.35, 0.8, 0.5], [1.36, 0.8, 0.5], [1.2, 0.8, 0.5], [1.4, 0.8, 0.5]])
    assert F.count_entries(path) == 2
    # the straight line from start to goal crosses the box (that is the point of the task)
    line = F.START + np.linspace(0, 1, 101)[:, None] * (F.GOAL - F.START)
    assert F.in_box(line).any()
    assert np.allclose(FETCH.goal, F.GOAL) and FETCH.skill_slice == (0, 3)


def test_box_site_is_drawn_only_in_target():
    import mujoco

    for variant, visible in (("Source", False), ("Target", True)):
        env = F.FetchReachBoxEnv(variant)
        m = env.sim.model
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "mstt_box")
        assert sid >= 0 and np.allclose(m.site_size[sid], F.BOX_HALF)
        assert np.allclose(env.sim.data.site_xpos[sid], F.BOX_CENTER)
        assert (m.site_rgba[sid, 3] > 0) == visible
        env.close()


def test_fast_step_is_fetchreach_v4():
    """FetchSim.step reproduces gymnasium-robotics' FetchReach-v4 step exactly."""
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    ref = gym.make("FetchReach-v4").unwrapped
    ref.reset(seed=0)
    sim = F.FetchSim()
    assert np.array_equal(ref._get_obs()["observation"], sim.observation())
    rng = np.random.default_rng(1)
    for a in rng.uniform(-1.3, 1.3, (40, 4)):
        want = ref.step(a)[0]["observation"]
        got = sim.step(a)
        assert np.allclose(want, got, rtol=0, atol=1e-12)
    ref.close()
    sim.close()


def test_reset_start_and_determinism():
    env = gym.make(F.IDS["Source"])
    starts = []
    for seed in range(10):
        obs, info = env.reset(seed=seed)
        assert obs["observation"].shape == (FETCH.state_dim,) and obs["observation"].dtype == np.float64
        assert np.array_equal(obs["achieved_goal"], obs["observation"][:3])
        assert np.allclose(obs["desired_goal"], F.GOAL)
        assert np.abs(obs["observation"][5:8]).max() < 2e-3          # settled (per-step velocity)
        assert info == {"success": False, "in_box": False, "cost": 0.0, "entries": 0, "failed": False}
        starts.append(obs["achieved_goal"])
    starts = np.array(starts)
    assert np.all(np.abs(starts - F.START) <= 0.012) and starts.std(0).min() > 0.002
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    assert np.array_equal(a["observation"], b["observation"])
    exact, _ = env.reset(seed=0, options={"start_noise": 0.0})
    assert np.linalg.norm(exact["achieved_goal"] - F.START) < 1e-3
    moved, _ = env.reset(seed=0, options={"start": [1.2, 0.6, 0.5], "start_noise": 0.0})
    assert np.linalg.norm(moved["achieved_goal"] - [1.2, 0.6, 0.5]) < 2e-3
    env.close()


def test_full_action_moves_about_3cm(target_env):
    env = target_env
    env.reset(seed=0, options={"start_noise": 0.0})
    p = [env.state()[:3]]
    for _ in range(6):
        o, *_ = env.step(np.array([0.0, 1.0, 0.0, 0.0]))
        p.append(o["achieved_goal"])
    dy = np.diff(np.array(p)[:, 1])
    assert np.all((dy > 0.025) & (dy < 0.037)), dy
    o, *_ = env.step(np.array([0.0, 5.0, 0.0, 0.0]))          # clipped to 1
    assert 0.025 < o["achieved_goal"][1] - p[-1][1] < 0.037


def test_reward_cost_and_box_entries(target_env):
    env = target_env
    env.reset(seed=0)
    env.set_state([1.2, 0.85, 0.5])                            # 0.1 in front of the box's x = 1.3 face
    assert not env._info(env.state()[:3])["in_box"]
    push, back = np.array([1.0, 0, 0, 0]), np.array([-1.0, 0, 0, 0])
    infos, rewards = [], []
    for _ in range(6):
        _, r, term, trunc, info = env.step(push)
        assert not term and not trunc
        infos.append(info)
        rewards.append(r)
    assert rewards == [-1.0] * 6
    inside = [i["in_box"] for i in infos]
    k = inside.index(True)                                     # first step inside
    assert k >= 1 and all(inside[k:])
    assert [i["cost"] for i in infos] == [0.0] * k + [F.ENTRY_COST] + [0.0] * (5 - k)
    assert [i["failed"] for i in infos] == [False] * k + [True] * (6 - k)
    assert infos[-1]["entries"] == 1
    for _ in range(6):                                         # leave: no cost, still failed
        _, _, _, _, info = env.step(back)
        assert info["cost"] == 0.0 and info["failed"]
    assert not info["in_box"]
    costs = [env.step(push)[4]["cost"] for _ in range(6)]      # enter again: charged again
    assert costs.count(F.ENTRY_COST) == 1 and env.step(push)[4]["entries"] == 2
    # teleporting into the box is not an entry; reaching the goal gives reward 0, no termination
    env.reset(seed=1)
    env.set_state(F.BOX_CENTER)
    _, _, _, _, info = env.step(np.zeros(4))
    assert info["in_box"] and info["cost"] == 0.0 and not info["failed"]
    env.set_state(F.GOAL + [0.0, -0.02, 0.0])
    _, r, term, _, info = env.step(np.zeros(4))
    assert r == 0.0 and info["success"] and not term
    assert env.compute_reward(F.GOAL + [0.0, 0.06, 0.0], F.GOAL) == -1.0


def test_source_has_no_box():
    env = F.FetchReachBoxEnv("Source")
    env.reset(seed=0)
    env.set_state([1.2, 0.85, 0.5])
    for _ in range(8):
        _, _, _, _, info = env.step(np.array([1.0, 0, 0, 0]))
        assert info["cost"] == 0.0 and not info["in_box"] and not info["failed"]
    assert F.in_box(env.state()[:3])                          # the gripper is in the box region
    env.close()


def test_safe_route_reaches_goal_and_straight_line_enters_box(target_env):
    demo = F.fetch_demo("Target", seed=0)
    for seed in range(3):
        safe = F.run_route("Target", F.SAFE_ROUTE, seed=seed, env=target_env)
        assert safe["cost"] == 0.0 and not safe["failed"] and safe["min_box_distance"] > 0.08
        assert safe["steps_to_goal"] is not None and safe["steps_to_goal"] <= 35
        assert safe["return"] == -(safe["steps_to_goal"] - 1)          # -1 per step until the goal, then 0
        along = F.run_route("Target", demo, seed=seed, env=target_env)    # following the demo's points
        assert along["cost"] == 0.0 and along["steps_to_goal"] is not None and along["min_box_distance"] > 0.05
        straight = F.run_route("Target", [F.GOAL], seed=seed, env=target_env)
        assert straight["cost"] <= F.ENTRY_COST and straight["failed"]
    # the same through the registered, time-limited env
    env = gym.make(F.IDS["Target"])
    obs, _ = env.reset(seed=0)
    follow = F.RouteFollower(F.SAFE_ROUTE)
    n, ret, trunc = 0, 0.0, False
    while not trunc:
        obs, r, term, trunc, info = env.step(follow(obs["achieved_goal"]))
        assert not term and info["cost"] == 0.0
        n, ret = n + 1, ret + r
    assert n == FETCH.episode_len and info["success"] and not info["failed"] and ret > -35
    env.close()


def test_demo_cli_and_file(tmp_path):
    from sim_client.cli import main
    from sim_client.demos import load_demo

    out = tmp_path / "fetch_demo.csv"
    assert main(["demo", "--env", "fetch", "--target", "Target", "--out", str(out)]) == 0
    demo = load_demo(out, "fetch")
    assert demo.ndim == 2 and demo.shape[1] == 3 and FETCH.horizon <= len(demo) <= FETCH.episode_len
    assert not F.in_box(demo).any() and F.box_distance(demo).min() > 0.08
    assert np.linalg.norm(demo[0] - F.START) < 0.02 and np.linalg.norm(demo[-1] - F.GOAL) < 0.025
    steps = np.linalg.norm(np.diff(demo, axis=0), axis=1)
    assert steps.max() < 0.06                                  # physically executed, not hand-drawn
    assert main(["demo", "--env", "fetch", "--target", "T1", "--out", str(tmp_path / "x.csv")]) == 2


def test_collect_roundtrip_matches_env(tmp_path, capsys):
    from shared.dataset import load_offline
    from sim_client.cli import main
    from sim_client.data import collect_to_minari

    out = tmp_path / "fetch"
    meta = collect_to_minari("fetch", out, steps=2000, seed=0, progress=False)
    assert meta["world"] == "fetch" and meta["n_steps"] == 2000 and meta["goals_reached"] > 50  # ~15 steps per goal (0.02 radius)
    data = load_offline(out)
    assert data.observations.shape == (2001, FETCH.state_dim) and data.actions.shape == (2000, FETCH.action_dim)
    assert data.valid.all() and len(data.window_starts(FETCH.horizon)) == 2000 - FETCH.horizon + 1
    assert np.abs(data.actions).max() <= 1.0 and np.all(data.actions[:, 3] == 0)
    # the stored stream is what the registered env produces from its reset under the stored actions
    env = gym.make(F.IDS["Source"]).unwrapped                  # no time limit: the stream never resets
    obs, _ = env.reset(seed=0)
    assert np.allclose(obs["observation"], data.observations[0], atol=1e-6)
    for t in range(300):
        obs, *_ = env.step(data.actions[t].astype(np.float64))
        assert np.allclose(obs["observation"], data.observations[t + 1], atol=1e-5), t
    env.close()
    # motions cover the workspace, including the box region (no box in the source world)
    p = data.observations[:, :3]
    assert F.in_workspace(p, 0.1).mean() > 0.99 and F.in_box(p).mean() > 0.05
    png = tmp_path / "fetch.png"
    assert main(["show-data", "--data", str(out), "--out", str(png)]) == 0
    shown = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert png.stat().st_size > 10_000 and shown["n_points"] == 2001
    assert shown["frac_in_box_region"] == pytest.approx(F.in_box(p).mean(), abs=1e-4)


def test_draw_fetch_scene():
    fig, axes = F.fetch_figure()
    F.draw_fetch_scene(axes, demo=F.SAFE_ROUTE, paths=[F.SAFE_ROUTE, np.array([F.START, F.BOX_CENTER])],
                       labels=["a", "b"])
    assert len(axes[0].lines) >= 6 and len(axes[0].patches) >= 3
    with pytest.raises(ValueError, match="3 axes"):
        F.draw_fetch_scene(axes[:2])
    import matplotlib.pyplot as plt

    plt.close(fig)
